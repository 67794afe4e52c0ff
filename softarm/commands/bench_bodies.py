"""``softarm bench bodies``: static scene, bodies and tracks against the simulation's truth (docs/perception.md).

Default camera (160x120) and grid (32^3), the simulated depth camera with its noise and dropouts, a
background learned beforehand from 30 frames of the empty cell (table, wall, force plate) with the arm
sweeping its workspace. Measured:

- separation: a hand (sphere r 4.5 cm) with its forearm (capsule r 4 cm, 25 cm) moving in a straight line
  toward a random point of the arm at 0.5 / 1 / 2 m/s, the arm at a random configuration; the true
  separation is the exact distance from the hand and forearm shapes to the link capsules. Error of
  ``separation_m`` over frames where the truth is within 1 m (p50/p95/max).
- approach speed: the error of ``approach_mps`` from the 3rd frame of a track on (age >= 3), against the true
  velocity along the true separation direction, per speed (p50/p95/p99/max, frames above 0.15 m/s, frames
  reading a closing speed more than 0.15 m/s below the truth); frames where it is withheld (None: the
  track's velocity still uncertain) are counted apart, and so are frames with more than one track (one
  body in the cell: a body counted twice).
- false bodies: 60 s at 30 Hz with the arm moving through its whole workspace and no one in the cell:
  frames with a body.
- a hand resting on the table: frames in which it is (still) a body.
- body velocity (``BodyTrack.body_velocity``, what the safety layer's yield reads) against the leading
  patch's ``velocity``, from a track's 5th frame on: the vector error on the approach runs above, and on
  standing bodies (a hand and forearm still, 0.1-0.6 m from an arm moving at up to 1 rad/s per joint, so
  that their nearest part changes): the speed read (truth 0), p50/p95/max and frames above 0.1 m/s.

Writes benchmarks/bodies.json with --json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="write the results to --out")
    parser.add_argument("--out", default="benchmarks/bodies.json", metavar="FILE",
                        help="where --json writes the results (default benchmarks/bodies.json)")
    parser.add_argument("--runs", type=int, default=20, help="approach runs per speed (default 20)")
    parser.add_argument("--seconds", type=float, default=60.0, help="false-body run length (default 60 s)")
    parser.add_argument("--seed", type=int, default=1, help="random seed of the runs (default 1)")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from controller.config import load_config
    from controller.control.arm_model import ArmModel
    from controller.perception.arm_depth import arm_segments
    from controller.perception.background import BackgroundLearner
    from controller.perception.bodies import capsule_nearest
    from controller.perception.mapper import CObstacleMapper
    from controller.perception.precompute import geometry_from_config, load_or_build
    from sim.scene.camera import SimDepthCamera
    from sim.scene.shapes import Capsule, Scene, Sphere, room

    t_wall = time.perf_counter()
    load0 = os.getloadavg()
    cfg = load_config(args.config)
    geom, cam = geometry_from_config(cfg)
    index = load_or_build(cfg, say=lambda m: print(f"softarm bench bodies: {m}", file=sys.stderr))
    arm = ArmModel.from_config(cfg.robot)
    rng = np.random.default_rng(args.seed)
    plate = Capsule((0.35, 0.35, 0.0), (0.35, 0.55, 0.0), 0.01)  # the force plate, standing in the arm plane
    static = [*room(), plate]
    mapper = CObstacleMapper(index, geom, cam, cfg.perception, cfg.camera)
    assert mapper.bodies is not None, "perception.bodies is off"
    sim = SimDepthCamera(cfg.camera, arm, Scene(static), seed=args.seed)
    learner = BackgroundLearner(cam, cfg.camera.depth_unit_m, cfg.camera.noise_m, cfg.perception.background_sigma)
    for _ in range(30):
        q = rng.uniform(-arm.limits, arm.limits)
        d = sim.render_metres(q).astype(np.float32)
        learner.add(d, mapper.arm_mask(d, q))
    bg = learner.result()
    rate = cfg.camera.rate_hz

    def fresh() -> CObstacleMapper:
        m = CObstacleMapper(index, geom, cam, cfg.perception, cfg.camera)
        assert m.bodies is not None
        m.bodies.set_background(bg)
        return m

    def true_sep(q: Any, hand: Any, elbow: Any) -> tuple[float, Any]:
        segs, radii = arm_segments(arm, q), arm.widths / 2
        best, pt = capsule_nearest(hand, segs, radii)[0] - 0.045, hand
        for s in np.linspace(0.0, 1.0, 120):
            p = hand + s * (elbow - hand)
            d = capsule_nearest(p, segs, radii)[0] - 0.04
            if d < best:
                best, pt = d, p
        return best, pt

    # ------------------------------------------------------------------ separation and approach speed
    sep_err: list[float] = []
    approach: dict[str, list[float]] = {}
    vel_err: dict[str, dict[str, list[float]]] = {}  # per speed: "body" / "patch" vector error, from age 5
    withheld: dict[str, int] = {}
    under: dict[str, int] = {}
    frames_run, frames_more_tracks = 0, 0
    for speed in (0.5, 1.0, 2.0):
        errs: list[float] = []
        key = f"{speed:g}"
        withheld[key] = under[key] = 0
        vel_err[key] = {"body": [], "patch": []}
        for _ in range(args.runs):
            m = fresh()
            q = rng.uniform(-0.8 * arm.limits, 0.8 * arm.limits)
            segs = arm_segments(arm, q)
            target = segs[int(rng.integers(3))][0] + rng.uniform(0.2, 0.9) * np.diff(segs[int(rng.integers(3))],
                                                                                       axis=0)[0]
            ang = rng.uniform(0, 2 * np.pi)
            start = target + 0.9 * np.array([np.cos(ang), np.sin(ang), 0.0]) + np.array([0, 0, rng.uniform(-.05, .1)])
            u = (target - start) / np.linalg.norm(target - start)
            for k in range(40):
                t = k / rate
                hand = start + u * speed * t
                elbow = hand - u * 0.25 + np.array([0.0, 0.0, 0.0])
                sim.scene = Scene([*static, Sphere(tuple(hand), 0.045), Capsule(tuple(hand), tuple(elbow), 0.04)])
                snap = m.update(sim.render_metres(q).astype(np.float32), q, stamp=t)
                truth, tp = true_sep(q, hand, elbow)
                if truth < 0.03:
                    break
                frames_run += 1
                frames_more_tracks += int(len(snap.tracks) > 1)  # one body in the cell
                if truth <= 1.0 and snap.separation_m is not None and np.isfinite(snap.separation_m):
                    sep_err.append(abs(snap.separation_m - truth))
                if snap.tracks and snap.tracks[0].age >= 5 and snap.tracks[0].body_velocity is not None:
                    v_true = speed * u
                    vel_err[key]["body"].append(float(np.linalg.norm(np.subtract(snap.tracks[0].body_velocity,
                                                                                 v_true))))
                    vel_err[key]["patch"].append(float(np.linalg.norm(np.subtract(snap.tracks[0].velocity, v_true))))
                if snap.tracks and snap.tracks[0].age >= 3:
                    if snap.approach_mps is None:  # uncertain: unknown to the consumers (docs/perception.md)
                        withheld[key] += 1
                        continue
                    _, _, axis_pt = capsule_nearest(tp, arm_segments(arm, q), arm.widths / 2)
                    n = (axis_pt - tp) / np.linalg.norm(axis_pt - tp)
                    true_mps = float(speed * u @ n)
                    errs.append(abs(snap.approach_mps - true_mps))
                    under[key] += int(snap.approach_mps < true_mps - 0.15)
        approach[key] = errs
    # ------------------------------------------------------------------ false bodies
    m = fresh()
    sim.scene = Scene(static)
    frames = int(args.seconds * rate)
    q = np.zeros(3)
    target = rng.uniform(-arm.limits, arm.limits)
    false_frames, max_bodies, status_frames = 0, 0, 0
    for k in range(frames):
        step = np.clip(target - q, -1.0 / rate, 1.0 / rate)  # 1 rad/s per joint
        q = q + step
        if np.all(np.abs(target - q) < 1e-6):
            target = rng.uniform(-arm.limits, arm.limits)
        snap = m.update(sim.render_metres(q).astype(np.float32), q, stamp=k / rate)
        false_frames += int(snap.bodies > 0)
        max_bodies = max(max_bodies, snap.bodies)
        status_frames += int(bool(snap.scene_status))
    # ------------------------------------------------------------------ hand on the table
    m = fresh()
    on_table, total = 0, 0
    for _ in range(60):
        q = rng.uniform(-arm.limits, arm.limits)
        hand = (float(rng.uniform(-0.6, 0.6)), -0.10 + 0.045, float(rng.uniform(-0.2, 0.3)))
        sim.scene = Scene([*static, Sphere(hand, 0.045)])
        m.reset_tracks()
        snap = m.update(sim.render_metres(q).astype(np.float32), q, stamp=float(total))
        total += 1
        on_table += int(snap.bodies >= 1)

    # ------------------------------------------------------------------ standing bodies (after the rest: the
    # figures above keep their draws)
    standing: dict[str, list[float]] = {"body": [], "patch": []}
    for _ in range(args.runs):
        m = fresh()
        q = rng.uniform(-0.8 * arm.limits, 0.8 * arm.limits)
        goal = rng.uniform(-0.8 * arm.limits, 0.8 * arm.limits)
        segs = arm_segments(arm, q)
        i = int(rng.integers(3))
        near = segs[i][0] + rng.uniform(0.2, 0.9) * (segs[i][1] - segs[i][0])
        ang = rng.uniform(0, 2 * np.pi)
        u = np.array([np.cos(ang), np.sin(ang), 0.0])
        hand = near + rng.uniform(0.15, 0.65) * u + np.array([0.0, 0.0, rng.uniform(-0.05, 0.1)])
        elbow = hand + 0.25 * u
        sim.scene = Scene([*static, Sphere(tuple(hand), 0.045), Capsule(tuple(hand), tuple(elbow), 0.04)])
        for k in range(40):
            q = q + np.clip(goal - q, -1.0 / rate, 1.0 / rate)
            truth, _tp = true_sep(q, hand, elbow)
            if truth < 0.03:
                break
            snap = m.update(sim.render_metres(q).astype(np.float32), q, stamp=k / rate)
            if snap.tracks and snap.tracks[0].age >= 5 and snap.tracks[0].body_velocity is not None:
                standing["body"].append(float(np.linalg.norm(snap.tracks[0].body_velocity)))
                standing["patch"].append(float(np.linalg.norm(snap.tracks[0].velocity)))

    def pct(a: list[float]) -> dict[str, float | None]:
        if not a:
            return {"p50": None, "p95": None, "p99": None, "max": None, "n": 0}
        x = np.asarray(a)
        return {"p50": round(float(np.percentile(x, 50)), 4), "p95": round(float(np.percentile(x, 95)), 4),
                "p99": round(float(np.percentile(x, 99)), 4), "max": round(float(x.max()), 4), "n": int(x.size)}

    out: dict[str, Any] = {
        "command": "softarm bench bodies --json", "grid": cfg.perception.grid,
        "image": f"{cfg.camera.width}x{cfg.camera.height}", "camera_noise_m": cfg.camera.noise_m,
        "invalid_fraction": cfg.camera.invalid_fraction, "load_average_at_start": [round(v, 2) for v in load0],
        "separation_error_m_within_1m": pct(sep_err),
        "approach_error_mps_from_frame_3": {k: {**pct(v), "above_0.15": sum(e > 0.15 for e in v),
                                                "under_by_0.15": under[k], "withheld": withheld[k]}
                                            for k, v in approach.items()},
        "approach_frames": frames_run, "approach_frames_more_tracks_than_bodies": frames_more_tracks,
        "body_velocity_error_mps_from_frame_5": {
            k: {w: {**pct(e), "above_0.15": sum(x > 0.15 for x in e)} for w, e in d.items()}
            for k, d in vel_err.items()},
        "standing_body_speed_mps_from_frame_5": {w: {**pct(e), "above_0.1": sum(x > 0.1 for x in e)}
                                                  for w, e in standing.items()},
        "false_bodies": {"seconds": args.seconds, "frames": frames, "frames_with_a_body": false_frames,
                         "max_bodies": max_bodies, "frames_with_status": status_frames},
        "hand_on_table": {"frames": total, "frames_as_body": on_table},
        "wall_s": round(time.perf_counter() - t_wall, 1),
        "load_average_at_end": [round(v, 2) for v in os.getloadavg()],
    }
    print(json.dumps(out, indent=1))
    if args.json:
        p = Path(args.out)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(out, indent=2) + "\n")
    return 0
