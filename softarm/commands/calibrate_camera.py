"""``softarm calibrate camera``: estimate the depth camera's pose from the arm itself.

Views (depth image + measured q) come from one of

- ``--source sim``: the simulated camera, mounted at the configured pose moved by ``--sim-shift`` /
  ``--sim-turn`` (what a real mounting error looks like), the arm at ``--views`` seeded configurations;
- ``--source recording:PATH``: an ``.npz`` with ``depth`` (N, H, W; uint16 counts of ``depth_unit_m``, or
  float metres) and ``q`` (N, joints), e.g. written by ``--save``;
- ``--source live``: a running controller service and camera driver over Zenoh: the command moves the arm
  through the configurations (``cmd/move``), waits for it to settle (telemetry q, q̇), takes the next depth
  frame captured after that and pairs it with the settled q.

The estimate (controller/perception/calibration.py) is printed with its residual and uncertainty; the
configuration file is changed only with ``--write`` (the old file is kept as FILE.bak).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", default="sim", help="sim | recording:PATH.npz | live (default sim)")
    parser.add_argument("--camera", default=None, help="camera name (default: the first camera)")
    parser.add_argument("--views", type=int, default=12, help="number of arm configurations (default 12)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the configurations (and the simulation)")
    parser.add_argument("--scene", default="empty", help="sim source: the scene preset (default empty)")
    parser.add_argument("--sim-shift", type=float, nargs=3, default=[0.02, -0.015, 0.015], metavar=("DX", "DY", "DZ"),
                        help="sim source: the real camera's offset from the configured pose (m, world)")
    parser.add_argument("--sim-turn", type=float, nargs=3, default=[1.0, -1.2, 0.8], metavar=("RX", "RY", "RZ"),
                        help="sim source: and its rotation (rotation vector, degrees, world axes)")
    parser.add_argument("--settle-s", type=float, default=0.5, help="live: q̇ small for this long = settled")
    parser.add_argument("--timeout-s", type=float, default=15.0, help="live: give up on a configuration after")
    parser.add_argument("--save", metavar="PATH", default=None, help="write the views to PATH (.npz)")
    parser.add_argument("--write", action="store_true",
                        help="write the calibrated pose into the --config file (kept as FILE.bak)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--connect", action="append", default=None, help="Zenoh endpoint to connect to")
    parser.add_argument("--listen", action="append", default=None, help="Zenoh endpoint to listen on")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from controller.config import load_config
    from controller.control.arm_model import ArmModel
    from controller.perception.calibration import CalibrationView, calibrate, calibration_configurations
    from controller.perception.camera_model import PinholeCamera

    cfg = load_config(args.config)
    if args.write and args.config is None:
        print("softarm calibrate camera: --write needs --config FILE (the embedded defaults are not a file)",
              file=sys.stderr)
        return 2
    cam_cfg = cfg.camera_named(args.camera)  # a ConfigError (unknown name) is reported by the CLI
    arm = ArmModel.from_config(cfg.robot)
    cam = PinholeCamera.from_config(cam_cfg)
    views: list[CalibrationView] = []
    truth: PinholeCamera | None = None
    if args.source == "sim":
        from controller.perception.calibration import perturbed
        from sim.scene.camera import SimDepthCamera
        from sim.scene.shapes import preset

        truth = perturbed(cam, args.sim_shift, args.sim_turn)
        simcam = SimDepthCamera(cam_cfg, arm, preset(args.scene), seed=args.seed)
        simcam.cam = truth
        for q in calibration_configurations(arm, args.views, seed=args.seed):
            views.append(CalibrationView(simcam.render_counts(q).astype(np.float32) * cam_cfg.depth_unit_m, q))
    elif args.source.startswith("recording:"):
        try:
            views = load_views(Path(args.source.split(":", 1)[1]), cam_cfg.depth_unit_m, arm.n)
        except (OSError, ValueError, KeyError) as exc:
            print(f"softarm calibrate camera: {exc}", file=sys.stderr)
            return 2
    elif args.source == "live":
        try:
            views = live_views(cfg, cam_cfg, calibration_configurations(arm, args.views, seed=args.seed), args)
        except (RuntimeError, TimeoutError) as exc:
            print(f"softarm calibrate camera: {exc}", file=sys.stderr)
            return 1
    else:
        print(f"softarm calibrate camera: unknown source {args.source!r} (sim, recording:PATH, live)", file=sys.stderr)
        return 2
    if args.save:
        save_views(Path(args.save), views, cam_cfg.depth_unit_m)
    try:
        res = calibrate(views, arm, cam, max_range=cam_cfg.max_range_m, noise_m=cam_cfg.noise_m)
    except ValueError as exc:
        print(f"softarm calibrate camera: {exc}", file=sys.stderr)
        return 1
    rep: dict[str, Any] = {"camera": cam_cfg.name, "source": args.source, **res.report()}
    if truth is not None:
        from controller.perception.calibration import rotation_angle_deg

        rep["sim_error_mm"] = round(1e3 * float(np.linalg.norm(res.camera.position - truth.position)), 3)
        rep["sim_error_deg"] = round(rotation_angle_deg(res.camera.rotation, truth.rotation), 4)
    new = res.camera_config(cam_cfg)
    rep["config"] = {"position_m": list(new.position_m), "look_at_m": list(new.look_at_m), "roll_deg": new.roll_deg}
    ok = res.converged and res.condition < 1e6
    rep["ok"] = ok
    if args.json:
        print(json.dumps(rep))
    else:
        _print_report(rep)
    if not ok:
        print("softarm calibrate camera: the estimate did not converge or the views do not constrain the pose; "
              "use more, more varied configurations", file=sys.stderr)
    if args.write:
        if not ok:
            print("softarm calibrate camera: not writing an unreliable estimate", file=sys.stderr)
            return 1
        from controller.config.load import update_camera_keys

        update_camera_keys(args.config, cam_cfg.name, position_m=new.position_m, look_at_m=new.look_at_m,
                           roll_deg=new.roll_deg)
        print(f"softarm calibrate camera: wrote camera {cam_cfg.name!r} pose to {args.config} (old file: "
              f"{args.config}.bak); run `softarm precompute --config {args.config}` to rebuild its arm depth cache",
              file=sys.stderr)
    return 0 if ok else 1


def _print_report(rep: dict[str, Any]) -> None:
    print(f"camera {rep['camera']}: {rep['views']} views, {rep['points']} arm points, {rep['inliers']} inliers")
    print(f"  position_m   {rep['position_m']}   ± {rep['std_position_mm']} mm (1σ)")
    print(f"  look_at_m    {rep['look_at_m']}   roll {rep['roll_deg']}°   ± {rep['std_rotation_deg']}° (1σ)")
    print(f"  moved by     {1e3 * rep['shift_from_configured_m']:.1f} mm, {rep['turn_from_configured_deg']:.3f}° from"
          " the configured pose")
    print(f"  residual     {rep['rms_residual_mm']} mm RMS; arm seen at its rendered depth "
          f"{100 * rep['arm_agreement_before']:.1f} % before, {100 * rep['arm_agreement_after']:.1f} % after")
    if "sim_error_mm" in rep:
        print(f"  sim truth    error {rep['sim_error_mm']} mm, {rep['sim_error_deg']}°")
    print(f"  config       {rep['config']}")


def load_views(path: Path, depth_unit_m: float, joints: int) -> list[Any]:
    import numpy as np

    from controller.perception.calibration import CalibrationView

    with np.load(path, allow_pickle=False) as z:
        depth, q = z["depth"], np.asarray(z["q"], dtype=float)
        unit = float(z["depth_unit_m"]) if "depth_unit_m" in z.files else depth_unit_m
    if depth.ndim != 3 or q.shape != (depth.shape[0], joints):
        raise ValueError(f"{path}: need depth (N, H, W) and q (N, {joints}); got {depth.shape} and {q.shape}")
    metres = depth.astype(np.float32) * np.float32(unit) if np.issubdtype(depth.dtype, np.integer) else depth
    return [CalibrationView(metres[i], q[i]) for i in range(depth.shape[0])]


def save_views(path: Path, views: list[Any], depth_unit_m: float) -> None:
    import numpy as np

    counts = np.stack([np.rint(np.asarray(v.depth_m) / depth_unit_m) for v in views]).clip(0, 65535).astype(np.uint16)
    np.savez_compressed(path, depth=counts, q=np.stack([v.q for v in views]), depth_unit_m=depth_unit_m)


def live_views(cfg: Any, cam_cfg: Any, qs: Any, args: argparse.Namespace) -> list[Any]:
    """Move the arm of a running service through ``qs``; one depth frame per settled configuration."""
    import threading

    import numpy as np

    from controller.perception.calibration import CalibrationView
    from controller.service.telemetry import decode, keys
    from drivers.camera.wire import FrameDecoder, depth_key
    from drivers.zenoh_session import open_session

    z = cfg.zenoh
    session = open_session(mode=z.mode, listen=args.listen if args.listen is not None else z.listen,
                           connect=args.connect if args.connect is not None else z.connect,
                           config_file=z.config_file or None)
    k = keys(z.robot)
    state: dict[str, Any] = {}
    frames: list[Any] = []
    lock = threading.Lock()
    dec = FrameDecoder((cam_cfg.width, cam_cfg.height))

    def on_state(sample: Any) -> None:
        try:
            doc = decode(sample.payload.to_bytes())
        except ValueError:
            return
        with lock:
            state.update(doc, rx=time.time())

    def on_depth(sample: Any) -> None:
        f = dec.decode(sample.payload.to_bytes())
        if f is not None:
            with lock:
                frames.append(f)
                del frames[:-4]

    subs = [session.declare_subscriber(k["state"], on_state),
            session.declare_subscriber(depth_key(z.robot, cam_cfg.name), on_depth)]
    views = []
    try:
        for i, q in enumerate(qs):
            session.put(f"{k['cmd']}/move", json.dumps({"q": [float(x) for x in q], "id": f"calib{i}"}))
            t0 = time.time()
            still_since: float | None = None
            q_meas = None
            while True:
                time.sleep(0.02)
                if time.time() - t0 > args.timeout_s:
                    raise TimeoutError(f"configuration {i} {np.round(q, 3).tolist()}: the arm did not settle within "
                                       f"{args.timeout_s:g} s (is the service running and RUNNING? state "
                                       f"{state.get('state')!r})")
                with lock:
                    qm, qd = state.get("q"), state.get("qd")
                if not qm or not qd or None in qm or None in qd:
                    continue
                still = max(abs(x) for x in qd) < 0.02 and float(np.max(np.abs(np.asarray(qm) - q))) < 0.1
                if still and still_since is None:
                    still_since = time.time()
                elif not still:
                    still_since = None
                if still_since is not None and time.time() - still_since >= args.settle_s:
                    q_meas = np.asarray(qm, dtype=float)
                    break
            t_settled = time.time()
            while True:
                time.sleep(0.02)
                with lock:
                    fresh = [f for f in frames if f.stamp > t_settled]
                if fresh:
                    views.append(CalibrationView(fresh[-1].metres(), q_meas))
                    break
                if time.time() - t_settled > 5.0:
                    raise RuntimeError(f"no depth frame from camera {cam_cfg.name!r} on "
                                       f"{depth_key(z.robot, cam_cfg.name)} (is `softarm camera` running?)")
            print(f"softarm calibrate camera: view {i + 1}/{len(qs)} at q = {np.round(q_meas, 3).tolist()}",
                  file=sys.stderr)
    finally:
        for s in subs:
            s.undeclare()
        session.close()
    return views
