"""``softarm background learn``: learn the static scene's per-pixel background depth (docs/perception.md).

The cell must be empty of people; the arm may be in view (its pixels are self-filtered at its q, so a
moving arm lets the background behind it be learned too). Sources:

- ``--source sim`` (default): the simulated camera and scene (``--scene``, default ``empty``: table and
  wall), the arm at ``--q`` or, with ``--sweep``, at random configurations over its workspace;
- ``--source zenoh``: the camera's depth frames on Zenoh, self-filtered at ``--q`` or, without it, at the
  q of the controller's newest ``telemetry/state`` (refused when neither is available).

Writes ``perception.background_file`` (default ``<cache_dir>/background-<camera>-<W>x<H>.npz``) atomically.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=60, help="frames to learn from (default 60)")
    parser.add_argument("--source", default="sim", choices=["sim", "zenoh"],
                        help="sim: the simulated camera and scene; zenoh: the camera's frames (default sim)")
    parser.add_argument("--scene", default="empty", help="sim source: the scene preset (default empty)")
    parser.add_argument("--q", type=float, nargs=3, default=None, metavar=("Q1", "Q2", "Q3"),
                        help="the arm's configuration while learning (rad)")
    parser.add_argument("--sweep", action="store_true", help="sim source: the arm at random configurations")
    parser.add_argument("--out", default=None, help="file to write (default perception.background_file)")
    parser.add_argument("--timeout", type=float, default=30.0, help="zenoh source: seconds to wait for frames")
    parser.add_argument("--connect", action="append", default=None, help="Zenoh endpoint to connect to")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from controller.config import load_config
    from controller.control.arm_model import ArmModel
    from controller.perception.background import BackgroundLearner, background_path, save_background
    from controller.perception.mapper import CObstacleMapper
    from controller.perception.precompute import geometry_from_config, load_or_build

    if args.frames < 3:
        print("softarm background learn: --frames must be at least 3", file=sys.stderr)
        return 2
    cfg = load_config(args.config)
    geom, cam = geometry_from_config(cfg)
    mapper = CObstacleMapper(load_or_build(cfg, say=lambda m: print(f"softarm background: {m}", file=sys.stderr)),
                             geom, cam, cfg.perception, cfg.camera)
    learner = BackgroundLearner(cam, cfg.camera.depth_unit_m, cfg.camera.noise_m, cfg.perception.background_sigma,
                                max_frames=args.frames)
    arm = ArmModel.from_config(cfg.robot)
    if args.source == "sim":
        from sim.scene.camera import SimDepthCamera
        from sim.scene.shapes import preset

        try:
            scene = preset(args.scene)
        except ValueError as exc:
            print(f"softarm background learn: {exc}", file=sys.stderr)
            return 2
        sim = SimDepthCamera(cfg.camera, arm, scene, seed=cfg.plant.seed)
        rng = np.random.default_rng(cfg.plant.seed)
        q0 = np.asarray(args.q if args.q is not None else [0.0, 0.0, 0.0], dtype=float)
        for _ in range(args.frames):
            q = rng.uniform(-arm.limits, arm.limits) if args.sweep else q0
            d = sim.render_metres(q).astype(np.float32)
            learner.add(d, mapper.arm_mask(d, q))
    else:
        from controller.service.telemetry import decode, keys
        from drivers.camera.wire import FrameDecoder, depth_key
        from drivers.zenoh_session import open_session

        z = cfg.zenoh
        session = open_session(mode=z.mode, listen=z.listen, connect=args.connect or z.connect,
                               config_file=z.config_file or None)
        dec = FrameDecoder((cfg.camera.width, cfg.camera.height))
        q_tel: list[np.ndarray] = []
        frames: list[np.ndarray] = []

        def on_state(sample: object) -> None:
            try:
                doc = decode(sample.payload.to_bytes())  # type: ignore[attr-defined]
                q_tel[:] = [np.asarray(doc["q"], dtype=float)]
            except (ValueError, KeyError, TypeError):
                pass

        def on_depth(sample: object) -> None:
            f = dec.decode(sample.payload.to_bytes())  # type: ignore[attr-defined]
            if f is not None and len(frames) < args.frames:
                frames.append(f.metres())

        subs = [session.declare_subscriber(keys(z.robot)["state"], on_state),
                session.declare_subscriber(depth_key(z.robot, cfg.camera.name), on_depth)]
        t_end = time.monotonic() + args.timeout
        while len(frames) < args.frames and time.monotonic() < t_end:
            time.sleep(0.05)
        for s in subs:
            s.undeclare()
        session.close()
        q_use = np.asarray(args.q, dtype=float) if args.q is not None else (q_tel[0] if q_tel else None)
        if q_use is None:
            print("softarm background learn: no --q and no controller telemetry: cannot self-filter the arm "
                  "(it would become background)", file=sys.stderr)
            return 1
        if len(frames) < 3:
            print(f"softarm background learn: {len(frames)} frames in {args.timeout:g} s", file=sys.stderr)
            return 1
        for d in frames:
            learner.add(d, mapper.arm_mask(d, q_use))
    bg = learner.result()
    path = Path(args.out) if args.out else background_path(cfg.perception, cfg.camera)
    save_background(bg, path)
    known = bg.depth > 0
    band = float(np.median(bg.band[known])) if known.any() else float("nan")
    print(f"{path}: {bg.frames} frames, {100 * bg.known_fraction:.1f} % of pixels known, median band "
          f"{1e3 * band:.1f} mm")
    return 0
