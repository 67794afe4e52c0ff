"""``softarm bench cobstacle``: C-obstacle update latency vs brute force and python-fcl, and precompute cost.

Cases: grids 32^3 and 64^3 at 160x120 and 320x240 (intrinsics scaled with the image), scenes empty /
beside / between (sim/scene/shapes.py presets), the arm at q0 in the image. Brute force = dense eq. 2 per cell
(numpy, the per-cell depth maps rendered beforehand, as the paper's offline data set) and python-fcl
(the arm's capsules per cell against 10k obstacle points as spheres of radius eps, in a dynamic AABB tree)
are timed on a random subsample of cells and extrapolated to the whole grid: the JSON says so.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

SCENES = ("empty", "beside", "between")
Q0 = (0.3, -0.4, 0.5)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="write the results to --out")
    parser.add_argument("--out", default="benchmarks/cobstacle.json", metavar="FILE",
                        help="where --json writes the results (default benchmarks/cobstacle.json)")
    parser.add_argument("--grids", type=int, nargs="+", default=[32, 64], metavar="N",
                        help="C-space grid sizes to measure, N cells per joint (default 32 64)")
    parser.add_argument("--images", nargs="+", default=["160x120", "320x240"], metavar="WxH",
                        help="depth image sizes to measure (default 160x120 320x240)")
    parser.add_argument("--repeat", type=int, default=200, help="updates per case (between: a quarter)")
    parser.add_argument("--no-e2e", action="store_true", help="skip the Zenoh end-to-end latency run")
    parser.add_argument("--only", choices=["all", "bodies"], default="all",
                        help="bodies: only the static-scene/bodies cost cases, merged into an existing --out")
    parser.add_argument("--two-cameras", action="store_true",
                        help="only the two-camera case (the default camera + sim/scene/camera.second_view, each with "
                             "its own index, fused per cell) against one camera, at --grids / --images; with --json "
                             "it is merged into --out under 'two_cameras', the other results are kept")


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _scaled(cfg: Any, width: int, height: int, grid: int) -> Any:
    f = 140.0 * width / 160.0
    cam = replace(cfg.camera, width=width, height=height, fx_px=f, fy_px=f, cx_px=width / 2, cy_px=height / 2)
    return replace(cfg, camera=cam, perception=replace(cfg.perception, grid=grid))


def _percentiles(ms: list[float]) -> dict[str, float]:
    import numpy as np

    a = np.asarray(ms)
    return {"p50": round(float(np.percentile(a, 50)), 3), "p99": round(float(np.percentile(a, 99)), 3)}


def _bruteforce_ms(mapper: Any, o: Any, cells: Any) -> float:
    """Dense eq. 2 for ``cells`` (flat indices) with their depth maps precomputed; ms for the whole grid."""
    import numpy as np

    from controller.perception.reference import quantised_pose_maps

    g = mapper.geom.grid
    tqs, uqs = mapper.thresholds(o)
    fars, nears = [], []
    for c in cells:
        idx = np.unravel_index(int(c), (g, g, g))
        fl, nl = [], []
        for link in range(3):
            seg = mapper.geom.link_segments(link)[int(np.ravel_multi_index(idx[: link + 1], (g,) * (link + 1)))]
            f, n = quantised_pose_maps(mapper, seg, float(mapper.geom.model_radius[link]))
            fl.append(f.astype(np.int32))
            nl.append(n.astype(np.int32))
        fars.append(np.stack(fl))
        nears.append(np.stack(nl))
    far = np.stack(fars)
    near = np.stack(nears)
    tq32 = np.stack([np.clip(t, -(2 ** 31), 2 ** 31 - 1).astype(np.int32) for t in tqs])  # (links, pixels)
    uq32 = np.stack([np.clip(u, -(2 ** 31), 2 ** 31 - 1).astype(np.int32) for u in uqs])
    t0 = time.perf_counter()
    for k in range(far.shape[0]):  # one cell at a time, as a dense per-cell evaluation does
        eq2 = (far[k] >= 0) & (far[k] >= tq32)
        inside = eq2 & (near[k] <= uq32)
        _occupied, _grey = inside.any(), (eq2 & ~inside).any()
    dt = time.perf_counter() - t0
    return 1e3 * dt / far.shape[0] * g ** 3


def _fcl_ms(mapper: Any, o: Any, cells: Any, rng: Any, npoints: int = 10_000) -> float | None:
    """python-fcl: the arm's 3 capsules per cell vs ``npoints`` obstacle points; ms for the whole grid."""
    try:
        import fcl
    except ImportError:
        return None
    import numpy as np

    flat = o.reshape(-1)
    ok = np.flatnonzero(np.isfinite(flat) & (flat > 0))
    if ok.size == 0:
        return 0.0
    pick = rng.choice(ok, size=min(npoints, ok.size), replace=ok.size < npoints)
    pts = mapper.cam.position + mapper.rays[pick] * flat[pick, None].astype(float)
    manager = fcl.DynamicAABBTreeCollisionManager()
    objs = [fcl.CollisionObject(fcl.Sphere(mapper.eps), fcl.Transform(p)) for p in pts]
    manager.registerObjects(objs)
    manager.setup()
    g = mapper.geom.grid
    arm = mapper.geom.arm
    radii = mapper.geom.model_radius
    t0 = time.perf_counter()
    for c in cells:
        idx = np.unravel_index(int(c), (g, g, g))
        q = np.array([mapper.geom.axes[j][idx[j]] for j in range(3)])
        p = arm.joint_positions(q)
        for k in range(3):
            a, b = np.r_[p[k], 0.0], np.r_[p[k + 1], 0.0]
            axis = (b - a) / np.linalg.norm(b - a)
            z = np.array([0.0, 0.0, 1.0])
            v = np.cross(z, axis)
            s, cth = float(np.linalg.norm(v)), float(z @ axis)
            vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
            rot = np.eye(3) + vx + vx @ vx * ((1 - cth) / max(s * s, 1e-12)) if s > 1e-9 else np.eye(3)
            obj = fcl.CollisionObject(fcl.Capsule(float(radii[k]), float(arm.lengths[k])),
                                      fcl.Transform(rot, 0.5 * (a + b)))
            data = fcl.CollisionData(request=fcl.CollisionRequest())
            manager.collide(obj, data, fcl.defaultCollisionCallback)
            if data.result.is_collision:
                break
    dt = time.perf_counter() - t0
    return 1e3 * dt / len(cells) * g ** 3


def _case(cfg: Any, grid: int, width: int, height: int, repeat: int, out: dict[str, Any]) -> None:
    import numpy as np

    from controller.control.arm_model import ArmModel
    from controller.perception.mapper import CObstacleMapper
    from controller.perception.precompute import build_index, geometry_from_config
    from controller.perception.reference import NumpyMarker
    from sim.scene.camera import SimDepthCamera
    from sim.scene.shapes import preset

    c = _scaled(cfg, width, height, grid)
    geom, cam = geometry_from_config(c)
    rss0 = _rss_mb()
    t0 = time.perf_counter()
    index = build_index(geom, cam)
    build_s = time.perf_counter() - t0
    pre = {"grid": grid, "image": f"{width}x{height}", "seconds": round(build_s, 2),
           "memory_mb": round(index.nbytes / 1e6, 1), "peak_rss_mb": round(_rss_mb(), 1),
           "rss_growth_mb": round(_rss_mb() - rss0, 1), "entries": index.entries,
           "groups": sum(li.groups for li in index.links)}
    out["precompute_all"].append(pre)
    print(f"precompute {grid}^3 {width}x{height}: {build_s:.1f} s, {pre['memory_mb']} MB", file=sys.stderr)
    mapper = CObstacleMapper(index, geom, cam, c.perception, c.camera)
    numpy_marker = NumpyMarker(mapper)
    arm = ArmModel.from_config(c.robot)
    q = np.asarray(Q0)
    rng = np.random.default_rng(0)
    for scene in SCENES:
        sim = SimDepthCamera(c.camera, arm, preset(scene), seed=1)
        frames = [sim.render_metres(q).astype(np.float32) for _ in range(8)]
        mapper.update(frames[0], q)  # warm
        n = repeat if scene != "between" else max(repeat // 4, 20)
        ms = []
        snap = None
        for i in range(n):
            t = time.perf_counter()
            snap = mapper.update(frames[i % len(frames)], q)
            ms.append(1e3 * (time.perf_counter() - t))
        assert snap is not None
        o = mapper.obstacle_map(frames[0], q)
        tq, uq = mapper.thresholds(o)
        scan_ms, numpy_ms = [], []
        for _ in range(10):
            t = time.perf_counter()
            mapper.mark(tq, uq)
            scan_ms.append(1e3 * (time.perf_counter() - t))
            t = time.perf_counter()
            numpy_marker.mark(tq, uq)
            numpy_ms.append(1e3 * (time.perf_counter() - t))
        cells = rng.choice(grid ** 3, size=48, replace=False)
        bf = _bruteforce_ms(mapper, o, cells)
        fc = _fcl_ms(mapper, o.seen, cells[:16], rng)
        pct = _percentiles(ms)
        case: dict[str, Any] = {"grid": grid, "image": f"{width}x{height}", "scene": scene, "update_ms": pct,
                "bruteforce_ms": round(bf, 1), "fcl_ms": None if fc is None else round(fc, 1),
                "scan_ms": _percentiles(scan_ms)["p50"], "numpy_scan_ms": _percentiles(numpy_ms)["p50"],
                "occupied_cells": int(snap.occupied.sum()),
                "occluded_cells": int(snap.occluded.sum()) if snap.occluded is not None else 0,
                "min_distance_m": snap.min_distance_m}
        p50 = pct["p50"]
        case["speedup_vs_bruteforce"] = round(bf / p50, 1) if p50 else None
        case["speedup_vs_fcl"] = round(fc / p50, 1) if fc and p50 else None
        out["cases"].append(case)
        print(f"  {scene:8s} update p50 {p50:7.2f} ms p99 {pct['p99']:7.2f} ms | brute force "
              f"{bf:9.1f} ms | fcl {case['fcl_ms']} ms | scan {case['scan_ms']} numpy {case['numpy_scan_ms']} ms"
              f" | occupied {case['occupied_cells']} occluded "
              f"{case['occluded_cells']}", file=sys.stderr)


def _bodies_cost(cfg: Any, width: int, height: int, grid: int = 32, frames: int = 300) -> dict[str, Any]:
    """What the static scene, bodies and tracks add per frame: the same frames (the arm moving, a hand
    crossing the cell, a background learned beforehand) through a mapper with perception.bodies on and one
    with it off, interleaved; wall-clock and thread-CPU p50/p99 of the update, and the difference."""
    import numpy as np

    from controller.control.arm_model import ArmModel
    from controller.perception.background import BackgroundLearner
    from controller.perception.mapper import CObstacleMapper
    from controller.perception.precompute import build_index, geometry_from_config
    from sim.scene.camera import SimDepthCamera
    from sim.scene.shapes import Scene, moving_forearm, moving_hand, room

    c = _scaled(cfg, width, height, grid)
    geom, cam = geometry_from_config(c)
    index = build_index(geom, cam)
    on = CObstacleMapper(index, geom, cam, c.perception, c.camera)
    off = CObstacleMapper(index, geom, cam, replace(c.perception, bodies=False), c.camera)
    arm = ArmModel.from_config(c.robot)
    sim = SimDepthCamera(c.camera, arm, Scene(room()), seed=3)
    learner = BackgroundLearner(cam, c.camera.depth_unit_m, c.camera.noise_m, c.perception.background_sigma)
    rng = np.random.default_rng(1)
    for _ in range(30):
        q = rng.uniform(-arm.limits, arm.limits)
        d = sim.render_metres(q).astype(np.float32)
        learner.add(d, on.arm_mask(d, q))
    assert on.bodies is not None
    on.bodies.set_background(learner.result())
    sim.scene = Scene(room(), [moving_hand(), moving_forearm()])
    qs = [np.asarray(Q0) + 0.3 * np.sin(np.array([1.0, 1.3, 1.7]) * k / 30) for k in range(64)]
    fr = [sim.render_metres(qs[k], k / 30).astype(np.float32) for k in range(64)]
    on.update(fr[0], qs[0])
    off.update(fr[0], qs[0])
    wall: dict[str, list[float]] = {"on": [], "off": []}
    cpu: dict[str, list[float]] = {"on": [], "off": []}
    bodies = []
    for k in range(frames):
        for name, m in (("on", on), ("off", off)):
            t, tc = time.perf_counter(), time.thread_time()
            snap = m.update(fr[k % 64], qs[k % 64], stamp=k / 30)
            wall[name].append(1e3 * (time.perf_counter() - t))
            cpu[name].append(1e3 * (time.thread_time() - tc))
            if name == "on":
                bodies.append(snap.bodies)
    w, cp = {k: _percentiles(v) for k, v in wall.items()}, {k: _percentiles(v) for k, v in cpu.items()}
    return {"grid": grid, "image": f"{width}x{height}", "scene": "hand + learned background, arm moving",
            "frames": frames, "update_ms_bodies_on": w["on"], "update_ms_bodies_off": w["off"],
            "cpu_ms_bodies_on": cp["on"], "cpu_ms_bodies_off": cp["off"],
            "added_ms_p50": round(w["on"]["p50"] - w["off"]["p50"], 3),
            "added_cpu_ms_p50": round(cp["on"]["p50"] - cp["off"]["p50"], 3),
            "mean_bodies": round(float(np.mean(bodies)), 2)}


def _e2e(cfg: Any, frames: int = 90) -> dict[str, Any]:
    """Capture stamp -> snapshot in the worker, through Zenoh on loopback, 64^3 at 160x120, scene beside."""
    import numpy as np

    from controller.control.arm_model import ArmModel
    from controller.perception.precompute import build_index, geometry_from_config
    from controller.perception.worker import PerceptionWorker
    from drivers.camera.publisher import DepthPublisher
    from drivers.zenoh_session import free_tcp_port, open_session
    from sim.scene.camera import SimDepthCamera
    from sim.scene.shapes import preset

    c = _scaled(cfg, 160, 120, 64)
    geom, cam = geometry_from_config(c)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    s_sub = open_session(listen=[ep], connect=[])
    s_pub = open_session(connect=[ep])
    q = np.asarray(Q0)
    worker = PerceptionWorker(c, session=s_sub, q_source=lambda: q, index=build_index(geom, cam))
    worker.start()
    try:
        pub = DepthPublisher(s_pub, c.zenoh.robot, c.camera.name, c.camera.depth_unit_m)
        sim = SimDepthCamera(c.camera, ArmModel.from_config(c.robot), preset("beside"))
        imgs = [sim.render_counts(q) for _ in range(8)]
        time.sleep(0.5)
        e2e = []
        for i in range(frames):
            before = worker.processed
            pub.publish(imgs[i % len(imgs)])  # stamped now: capture == publish (no simulated sensor latency)
            end = time.monotonic() + 1.0
            while worker.processed == before and time.monotonic() < end:
                time.sleep(0.0002)
            snap = worker.latest()
            if snap is not None and worker.processed > before:
                e2e.append(snap.stats["e2e_ms"])
            time.sleep(1 / 30)
        pub.close()
    finally:
        worker.stop()
        s_pub.close()
        s_sub.close()
    return {"grid": 64, "image": "160x120", "scene": "beside", "frames": len(e2e), **_percentiles(e2e),
            "note": "capture stamp (publish time) to snapshot swapped in, Zenoh tcp loopback, 30 Hz, "
                    "excludes the sensor's own latency (camera.latency_ms)"}


def _accuracy(cfg: Any, grid: int = 32, trials: int = 20) -> dict[str, Any]:
    """Against exact geometry: random spheres the camera sees, cells within eps of one (capsule-sphere
    distance at the cell centre) must be occupied; the rest of the occupied cells are false positives."""
    import numpy as np

    from controller.perception.mapper import CObstacleMapper
    from controller.perception.precompute import build_index, geometry_from_config
    from sim.scene.camera import SimDepthCamera
    from sim.scene.shapes import Scene, Sphere, wall

    c = _scaled(cfg, 160, 120, grid)
    geom, cam = geometry_from_config(c)
    mapper = CObstacleMapper(build_index(geom, cam), geom, cam, c.perception, c.camera)
    arm = geom.arm
    qs = np.stack(np.meshgrid(*geom.axes, indexing="ij"), axis=-1).reshape(-1, 3)
    th = np.cumsum(qs, axis=1)
    steps = arm.lengths * np.stack([-np.sin(th), np.cos(th)], axis=-1).transpose(0, 2, 1)
    joints = np.concatenate([np.broadcast_to(arm.base, (len(qs), 1, 2)),
                             arm.base + np.cumsum(steps, axis=2).transpose(0, 2, 1)], axis=1)
    a3 = np.concatenate([joints[:, :-1], np.zeros((len(qs), 3, 1))], axis=2)
    b3 = np.concatenate([joints[:, 1:], np.zeros((len(qs), 3, 1))], axis=2)
    rng = np.random.default_rng(5)
    sim = SimDepthCamera(c.camera, arm, Scene())
    truly = fp = missed = 0
    for _ in range(trials):
        ctr = np.array([rng.uniform(-0.5, 0.5), rng.uniform(0.0, 0.7), rng.uniform(-0.02, 0.1)])
        r = float(rng.uniform(0.03, 0.12))
        sim.scene = Scene([wall(-1.0), Sphere((float(ctr[0]), float(ctr[1]), float(ctr[2])), r)])
        snap = mapper.update(sim.render_metres(None, noise=False).astype(np.float32))
        w = b3 - a3
        t = np.clip(np.einsum("nkj,nkj->nk", ctr - a3, w) / np.einsum("nkj,nkj->nk", w, w), 0, 1)
        dist = np.linalg.norm(ctr - (a3 + t[..., None] * w), axis=2) - arm.widths / 2 - r
        exact = (dist.min(axis=1) <= mapper.eps).reshape(snap.occupied.shape)
        truly += int(exact.sum())
        missed += int((exact & ~snap.occupied).sum())
        fp += int((snap.occupied & ~exact).sum())
    return {"grid": grid, "image": "160x120", "spheres": trials, "colliding_cells": truly, "missed_cells": missed,
            "false_positive_cells": fp, "false_positive_rate": round(fp / max(fp + truly - missed, 1), 3),
            "note": "false_positive_rate = false positives / occupied cells; spheres r 3-12 cm near the arm "
                    "plane, noise-free, no arm in the image (nothing self-filtered)"}


def _two_cameras(cfg: Any, grid: int, width: int, height: int, repeat: int) -> dict[str, Any]:
    """Per frame: one camera's update vs two cameras' updates + the per-cell fusion, on the same frames."""
    import numpy as np

    from controller.control.arm_model import ArmModel
    from controller.perception.fusion import fuse, map_jointly
    from controller.perception.mapper import CObstacleMapper
    from controller.perception.precompute import build_index, geometry_from_config
    from sim.scene.camera import SimDepthCamera, second_view
    from sim.scene.shapes import preset

    c = _scaled(cfg, width, height, grid)
    cams = [c.camera, second_view(c.camera)]
    arm = ArmModel.from_config(c.robot)
    mappers, build_s = [], []
    for cam in cams:
        t0 = time.perf_counter()
        geom, pc = geometry_from_config(c, cam)
        mappers.append(CObstacleMapper(build_index(geom, pc), geom, pc, c.perception, cam))
        build_s.append(round(time.perf_counter() - t0, 2))
    q = np.asarray(Q0)
    res: dict[str, Any] = {"grid": grid, "image": f"{width}x{height}", "second_view": list(cams[1].position_m),
                           "precompute_s": build_s, "scenes": {}}
    grey_policy = c.perception.grey_policy == "occupied"
    for scene in ("beside", "occluder"):
        frames = [[SimDepthCamera(cam, arm, preset(scene), seed=k).render_metres(q).astype(np.float32)
                   for k in range(8)] for cam in cams]
        one, second, two, fuse_ms, par = [], [], [], [], []
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(2)  # what FusedWorker does: one thread per camera (the kernels release the GIL)
        for i in range(repeat):
            t0 = time.perf_counter()
            futs = [pool.submit(mappers[j].update, frames[j][i % 8], q) for j in range(2)]
            fuse([f.result() for f in futs], ["cam0", "cam1"], grey_counts=grey_policy)
            par.append((time.perf_counter() - t0) * 1e3)
        pool.shutdown()
        # the same frames through map_jointly (the second scan continues the first's occupancy, one grid),
        # on fresh mappers so the body trackers see the same frame sequence as the separate ones
        joint_mappers = [CObstacleMapper(m.index, m.geom, m.cam, c.perception, cam)
                         for m, cam in zip(mappers, cams, strict=True)]
        joint, cpu_one, cpu_second, cpu_two, cpu_joint = [], [], [], [], []
        cpu = time.thread_time  # CPU time of this thread: what the other engineers' load does not inflate
        for i in range(repeat):
            c0, t0 = cpu(), time.perf_counter()
            s0 = mappers[0].update(frames[0][i % 8], q)
            c1, t1 = cpu(), time.perf_counter()
            s1 = mappers[1].update(frames[1][i % 8], q)
            c2, t2 = cpu(), time.perf_counter()
            f = fuse([s0, s1], ["cam0", "cam1"], grey_counts=grey_policy)
            c3, t3 = cpu(), time.perf_counter()
            map_jointly(joint_mappers, [(frames[j][i % 8], q, 0.0, i) for j in range(2)], ["cam0", "cam1"],
                        grey_counts=grey_policy)
            c4, t4 = cpu(), time.perf_counter()
            one.append((t1 - t0) * 1e3)
            second.append((t2 - t1) * 1e3)
            two.append((t3 - t0) * 1e3)
            fuse_ms.append((t3 - t2) * 1e3)
            joint.append((t4 - t3) * 1e3)
            cpu_one.append((c1 - c0) * 1e3)
            cpu_second.append((c2 - c1) * 1e3)
            cpu_two.append((c3 - c0) * 1e3)
            cpu_joint.append((c4 - c3) * 1e3)
        n = float(s0.occupied.size)
        # "one camera" as either view alone, on average (the oblique view's own cost differs from the front's)
        single = float(np.mean([np.percentile(cpu_one, 50), np.percentile(cpu_second, 50)]))
        res["scenes"][scene] = {
            "one_camera_ms": _percentiles(one), "second_camera_alone_ms": _percentiles(second),
            "two_cameras_ms": _percentiles(two), "fuse_ms": _percentiles(fuse_ms),
            "two_cameras_parallel_wall_ms": _percentiles(par),
            "ratio_p50": round(float(np.percentile(two, 50) / np.percentile(one, 50)), 3),
            "ratio_parallel_wall_p50": round(float(np.percentile(par, 50) / np.percentile(one, 50)), 3),
            "two_cameras_joint_ms": _percentiles(joint),
            "ratio_joint_p50": round(float(np.percentile(joint, 50) / np.percentile(one, 50)), 3),
            "cpu_one_camera_ms": _percentiles(cpu_one), "cpu_two_cameras_ms": _percentiles(cpu_two),
            "cpu_two_cameras_joint_ms": _percentiles(cpu_joint),
            "ratio_cpu_p50": round(float(np.percentile(cpu_two, 50) / np.percentile(cpu_one, 50)), 3),
            "ratio_cpu_joint_p50": round(float(np.percentile(cpu_joint, 50) / np.percentile(cpu_one, 50)), 3),
            "cpu_second_camera_alone_ms": _percentiles(cpu_second),
            "ratio_cpu_vs_mean_single_p50": round(float(np.percentile(cpu_two, 50) / single), 3),
            "ratio_cpu_joint_vs_mean_single_p50": round(float(np.percentile(cpu_joint, 50) / single), 3),
            "grey_share_one": round(float(s0.stats["occluded_cells"]) / n, 4),
            "grey_share_two": round(float(f.stats["occluded_cells"]) / n, 4),
            "occupied_share_one": round(float(s0.stats["occupied_cells"]) / n, 4),
            "occupied_share_two": round(float(f.stats["occupied_cells"]) / n, 4)}
        print(f"two cameras {grid}^3 {width}x{height} {scene}: {res['scenes'][scene]}", file=sys.stderr)
    return res


def run(args: argparse.Namespace) -> int:
    import platform

    import numpy as np

    from controller.config import load_config
    from controller.perception.precompute import build_index, geometry_from_config

    cfg = load_config(args.config)
    if args.only == "bodies":
        return _run_bodies_only(cfg, args)
    if args.two_cameras:
        two = {"load_average_at_start": [round(v, 2) for v in os.getloadavg()],
               "command": "softarm bench cobstacle --two-cameras --json --grids 64 --images 160x120",
               "cases": [_two_cameras(cfg, g, int(im.split("x")[0]), int(im.split("x")[1]), args.repeat)
                         for im in args.images for g in args.grids],
               "load_average_at_end": [round(v, 2) for v in os.getloadavg()]}
        if args.json:
            p = Path(args.out)
            doc = json.loads(p.read_text()) if p.exists() else {}
            doc["two_cameras"] = two
            p.write_text(json.dumps(doc, indent=2) + "\n")
            print(f"wrote {p} (two_cameras)", file=sys.stderr)
        else:
            print(json.dumps(two, indent=2))
        return 0
    # compile (or load from numba's cache) every kernel first, so no case pays for it
    t0 = time.perf_counter()
    small = _scaled(cfg, 48, 36, 8)
    build_index(*geometry_from_config(small))
    jit_s = time.perf_counter() - t0
    out: dict[str, Any] = {"machine": f"{platform.machine()} {platform.python_version()}, numpy {np.__version__}",
                           "load_average_at_start": [round(v, 2) for v in os.getloadavg()],
                           "command": "softarm bench cobstacle --json", "q0": list(Q0),
                           "jit_warmup_s": round(jit_s, 2), "cases": [], "precompute_all": [],
                           "method": {"bruteforce": "numpy dense eq. 2 per cell, per-cell depth maps precomputed, "
                                                    "timed on 48 random cells and extrapolated to the grid",
                                      "scan_ms": "the compiled tile scan alone (p50 of 10); numpy_scan_ms: the "
                                                  "same scan vectorised in numpy (reference.NumpyMarker)",
                                      "fcl": "python-fcl: 3 capsules per cell vs 10k obstacle points (spheres of "
                                             "radius eps, DynamicAABBTreeCollisionManager), timed on 16 random "
                                             "cells and extrapolated; null if python-fcl is not installed"}}
    for image in args.images:
        w, h = (int(v) for v in image.split("x"))
        for grid in args.grids:
            _case(cfg, grid, w, h, args.repeat, out)
    out["bodies_cost"] = [_bodies_cost(cfg, *(int(v) for v in image.split("x"))) for image in args.images]
    out["accuracy"] = _accuracy(cfg)
    print(f"accuracy: {out['accuracy']}", file=sys.stderr)
    goal = [p for p in out["precompute_all"] if p["grid"] == 64 and p["image"] == "160x120"]
    out["precompute"] = goal[0] if goal else out["precompute_all"][0]
    if not args.no_e2e:
        out["e2e_ms"] = _e2e(cfg)
        print(f"end-to-end capture -> snapshot: p50 {out['e2e_ms']['p50']} ms p99 {out['e2e_ms']['p99']} ms",
              file=sys.stderr)
    if args.json:
        p = Path(args.out)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {p}", file=sys.stderr)
    else:
        print(json.dumps(out, indent=2))
    return 0


def _run_bodies_only(cfg: Any, args: argparse.Namespace) -> int:
    """Only the bodies cost cases; with --json they replace ``bodies_cost`` in an existing --out."""
    cases = []
    for image in args.images:
        w, h = (int(v) for v in image.split("x"))
        case = _bodies_cost(cfg, w, h)
        print(f"  bodies {case['image']}: added p50 {case['added_ms_p50']} ms wall, {case['added_cpu_ms_p50']} ms "
              f"CPU (on {case['update_ms_bodies_on']}, off {case['update_ms_bodies_off']})", file=sys.stderr)
        cases.append(case)
    if args.json:
        p = Path(args.out)
        doc = json.loads(p.read_text()) if p.exists() else {}
        doc["bodies_cost"] = cases
        doc["bodies_cost_load_average"] = [round(v, 2) for v in os.getloadavg()]
        doc["bodies_cost_command"] = "softarm bench cobstacle --only bodies --json"
        p.write_text(json.dumps(doc, indent=2) + "\n")
    return 0
