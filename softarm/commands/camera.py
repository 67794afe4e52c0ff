"""``softarm camera --source SRC``: a depth camera driver publishing frames over Zenoh (docs/depth-wire.md).

Sources: ``sim`` (the simulated scene with the arm at a fixed q, rendered with noise, dropouts and the
configured latency), ``file:PATH`` (a folder of 16-bit PNGs or a .npy/.npz stack, at --rate, optionally
--loop), ``device:SPEC`` (an OpenCV capture that delivers 16-bit depth), ``realsense[:SERIAL|:FILE]`` (Intel
RealSense through librealsense, drivers/camera/realsense.py: the device's intrinsics and depth scale are checked
against the configuration and its precomputed index, its timestamps mapped to this host's clock; exposure,
latency and clock offset are published on ``softarm/<robot>/camera/<cam>/info`` once a second).
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from collections.abc import Iterator
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", default="sim",
                        help="sim | file:PATH | device:SPEC | realsense[:SERIAL|:RECORDING.bag/.db3] (default sim)")
    parser.add_argument("--camera", default=None, help="which configured camera this driver is (default the first)")
    parser.add_argument("--write-intrinsics", action="store_true",
                        help="realsense: write the device's intrinsics and depth scale into --config FILE (then "
                             "run softarm precompute) instead of refusing when they differ")
    parser.add_argument("--rate", type=float, default=None, help="frames per second (default camera.rate_hz)")
    parser.add_argument("--loop", action="store_true", help="file source: start again at the end")
    parser.add_argument("--scene", default="hand", help="sim source: empty | beside | between | hand")
    parser.add_argument("--q", type=float, nargs=3, default=[0.3, -0.4, 0.5], metavar=("Q1", "Q2", "Q3"),
                        help="sim source: the arm's fixed configuration (rad)")
    parser.add_argument("--truth", action="store_true",
                        help="sim source: render the arm and hand where the plant process says they are "
                             "(its sim_truth channel, sim/demo/truth.py) instead of the fixed --q and --scene")
    parser.add_argument("--frames", type=int, default=0, help="stop after N frames (0 = run until interrupted)")
    parser.add_argument("--connect", action="append", default=None, help="Zenoh endpoint to connect to")
    parser.add_argument("--listen", action="append", default=None, help="Zenoh endpoint to listen on")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from controller.config import load_config
    from drivers.camera.publisher import DepthPublisher, info_key
    from drivers.camera.sources import DeviceSource, FileSource, SourceError
    from drivers.zenoh_session import open_session

    cfg = load_config(args.config)
    cam = cfg.camera_named(args.camera)
    rate = args.rate or cam.rate_hz
    latency = cam.latency_ms / 1e3
    frames: Iterator[np.ndarray]
    rsrc = None
    capture_stamp: list[float | None] = [None]  # set by a source that knows when its image was true
    z = cfg.zenoh
    session = None
    truth = None
    if args.truth:  # the truth subscriber needs the session before the frames start
        session = open_session(mode=z.mode, listen=args.listen if args.listen is not None else z.listen,
                               connect=args.connect if args.connect is not None else z.connect,
                               config_file=z.config_file or None)
    try:
        if args.source == "sim" and args.truth:
            from controller.control.arm_model import ArmModel
            from sim.demo.truth import TruthScene
            from sim.scene.camera import SimDepthCamera

            truth = TruthScene(session, z.robot, args.q)
            simcam = SimDepthCamera(cam, ArmModel.from_config(cfg.robot), truth.scene(), seed=cfg.plant.seed)

            def truth_frames() -> Iterator[np.ndarray]:
                while True:
                    q, simcam.scene, stamp = truth.pose()
                    capture_stamp[0] = stamp
                    yield simcam.render_counts(q)

            frames = truth_frames()
        elif args.source == "sim":
            from controller.control.arm_model import ArmModel
            from sim.scene.camera import SimDepthCamera
            from sim.scene.shapes import preset

            simcam = SimDepthCamera(cam, ArmModel.from_config(cfg.robot), preset(args.scene), seed=cfg.plant.seed)
            q = np.asarray(args.q, dtype=float)
            t0 = time.monotonic()
            frames = (simcam.render_counts(q, time.monotonic() - t0) for _ in iter(int, 1))
        elif args.source.startswith("file:"):
            frames = iter(FileSource(args.source[5:], loop=args.loop))
            latency = 0.0
        elif args.source.startswith("device:"):
            frames = iter(DeviceSource(args.source[7:]))
            latency = 0.0
        elif args.source == "realsense" or args.source.startswith("realsense:"):
            rsrc = _realsense(args, cfg, cam)
            if isinstance(rsrc, int):
                return rsrc
            rate = args.rate or rsrc.intrinsics.fps
            latency = 0.0

            def rs_frames() -> Iterator[np.ndarray]:
                for counts in rsrc:
                    capture_stamp[0] = rsrc.last.capture_s if rsrc.last is not None else None
                    yield counts

            frames = rs_frames()
        else:
            print(f"softarm camera: unknown source {args.source!r} (sim, file:PATH, device:SPEC, realsense)",
                  file=sys.stderr)
            if session is not None:
                session.close()
            return 2
    except (SourceError, ValueError) as exc:
        print(f"softarm camera: {exc}", file=sys.stderr)
        if session is not None:
            session.close()
        return 2
    if session is None:
        session = open_session(mode=z.mode, listen=args.listen if args.listen is not None else z.listen,
                               connect=args.connect if args.connect is not None else z.connect,
                               config_file=z.config_file or None)
    pub = DepthPublisher(session, z.robot, cam.name, cam.depth_unit_m)
    print(f"softarm camera: {args.source} -> {pub.key} at {rate:g} Hz", file=sys.stderr)
    info_pub = session.declare_publisher(info_key(z.robot, cam.name)) if rsrc is not None else None
    next_info = time.monotonic() + 1.0
    delay: collections.deque[tuple[float, float, np.ndarray]] = collections.deque()
    period = 1.0 / rate
    nxt = time.monotonic()
    sent = 0
    try:
        while args.frames <= 0 or sent < args.frames:
            now = time.monotonic()
            if now >= nxt:
                nxt += period
                if nxt < now:  # overrun: skip missed periods, never burst
                    nxt = now + period
                try:
                    counts = next(frames)
                except StopIteration:
                    break
                except SourceError as exc:
                    print(f"softarm camera: {exc}", file=sys.stderr)
                    return 1
                if counts.shape != (cam.height, cam.width):
                    print(f"softarm camera: frame {counts.shape[1]}x{counts.shape[0]} is not the configured "
                          f"{cam.width}x{cam.height}", file=sys.stderr)
                    return 1
                stamp = capture_stamp[0] if capture_stamp[0] is not None else time.time()
                # the configured latency runs from the capture (the pose's time), not from the render
                delay.append((now + latency - max(0.0, time.time() - stamp), stamp, counts))
            while delay and delay[0][0] <= time.monotonic():
                _, stamp, counts = delay.popleft()
                pub.publish(counts, stamp)
                sent += 1
            if info_pub is not None and rsrc is not None and time.monotonic() >= next_info:
                next_info += 1.0
                info_pub.put(json.dumps(rsrc.stats()))
            wake = min(nxt, delay[0][0]) if delay else nxt
            time.sleep(max(0.0, wake - time.monotonic()))
        while delay:  # flush what is still in the latency line
            due, stamp, counts = delay.popleft()
            time.sleep(max(0.0, due - time.monotonic()))
            pub.publish(counts, stamp)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: a normal stop
        print(f"softarm camera: stopped after {sent} frames", file=sys.stderr)
    finally:
        if truth is not None:
            truth.close()
        if rsrc is not None:
            print(f"softarm camera: {json.dumps(rsrc.stats())}", file=sys.stderr)
            rsrc.close()
        if info_pub is not None:
            info_pub.undeclare()
        pub.close()
        session.close()
    print(f"softarm camera: published {pub.seq} frames", file=sys.stderr)
    return 0


def _realsense(args: argparse.Namespace, cfg: Any, cam: Any) -> Any:
    """The RealSense source, or an exit code when the device and the configuration disagree."""
    from controller.config.load import update_camera_keys
    from controller.perception.device_check import cache_mismatch, config_mismatches
    from drivers.camera.realsense import RealSenseSource, parse_mode

    spec = args.source.partition(":")[2]
    mode = parse_mode(cam.device_mode, (cam.width, cam.height, cam.rate_hz))
    src = RealSenseSource(spec, (cam.width, cam.height), mode, loop=args.loop)
    i = src.intrinsics
    dev = i.perception()
    print(f"softarm camera: {i.name or 'RealSense'} {i.serial} {i.width}x{i.height}@{i.fps:g} depth scale "
          f"{i.depth_scale_m:g} m, decimated x{i.decimation.k} to {cam.width}x{cam.height}: fx {dev['fx_px']:.3f} "
          f"fy {dev['fy_px']:.3f} cx {dev['cx_px']:.3f} cy {dev['cy_px']:.3f}", file=sys.stderr)
    problems = config_mismatches(cam, dev)
    if problems and args.write_intrinsics:
        src.close()
        if args.config is None:
            print("softarm camera: --write-intrinsics needs --config FILE", file=sys.stderr)
            return 2
        update_camera_keys(args.config, cam.name, **{k: (round(float(v), 4) if k not in ("width", "height") else
                                                         int(v)) for k, v in dev.items()})
        print(f"softarm camera: wrote the device's intrinsics and depth scale for {cam.name!r} into {args.config} "
              f"(old file {args.config}.bak); now run `softarm precompute --config {args.config}` and start again",
              file=sys.stderr)
        return 0
    if problems:
        src.close()
        print("softarm camera: refusing: the device disagrees with the configuration, which the controller maps "
              "frames with:\n  " + "\n  ".join(problems) + "\n  (use --write-intrinsics --config FILE to take the "
              "device's values, then softarm precompute)", file=sys.stderr)
        return 2
    why = cache_mismatch(cfg, cam, dev)
    if why:
        src.close()
        print(f"softarm camera: refusing: {why}", file=sys.stderr)
        return 2
    return src
