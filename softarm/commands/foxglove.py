"""``softarm foxglove [--port 8765]``: the live view of a running controller (or demo) in Foxglove.

A Zenoh client like ``softarm monitor`` (same endpoint choice: ``--connect``, an explicit ``--config``, a
running demo's run file, the built-in ``zenoh.connect``) that serves the Foxglove SDK's WebSocket server on
``127.0.0.1`` (``--host`` to change it: the server has no authentication). In Foxglove: open connection →
Foxglove WebSocket → the printed URL, then import ``config/foxglove/softarm.layout.json``. Topics and
schemas: docs/foxglove.md (the same as a ``softarm record`` file's).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", type=int, default=8765,
                        help="WebSocket port to serve on (default 8765; 0: any free port, printed)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to serve on (default 127.0.0.1, this computer only; the server has no "
                             "authentication, so think twice before 0.0.0.0)")
    parser.add_argument("--connect", action="append", default=None, metavar="EP",
                        help="Zenoh endpoint of the controller, repeatable (default: what a running demo or "
                             "controller announced on this host, else zenoh.connect of the config)")
    parser.add_argument("--robot", default=None, help="robot name in the keys (default: zenoh.robot of the config)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds (default: until Ctrl-C / SIGTERM)")
    parser.add_argument("--depth-rate", type=float, default=5.0, metavar="HZ",
                        help="convert at most this many depth frames a second into obstacle points (default 5)")
    parser.add_argument("--write-layout", metavar="FILE", default=None,
                        help="write the Foxglove layout (the one shipped in config/foxglove/) to FILE and exit")


def run(args: argparse.Namespace) -> int:
    import signal
    import sys
    import threading
    import time

    from controller.config import load_config
    from softarm.clients.foxglove import import_sdk

    try:
        import_sdk()
    except RuntimeError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    if args.write_layout:
        from softarm.clients.foxglove_layout import layout_json

        with open(args.write_layout, "w", encoding="utf-8") as f:
            f.write(layout_json())
        print(f"foxglove: layout written to {args.write_layout}")
        return 0
    if not 0 <= args.port <= 65535:
        print(f"softarm foxglove: --port {args.port}: must be in [0, 65535]", file=sys.stderr)
        return 2
    if args.duration is not None and args.duration <= 0:
        print(f"softarm foxglove: --duration {args.duration}: must be > 0 seconds", file=sys.stderr)
        return 2
    cfg = load_config(args.config)
    robot = args.robot or cfg.zenoh.robot
    from drivers.zenoh_session import open_session
    from softarm.clients.attach import resolve, silence_hint
    from softarm.clients.foxglove import FoxgloveBridge
    from softarm.clients.foxglove_layout import SHIPPED

    att = resolve(args.connect, args.config, cfg)
    print(att.line("foxglove"), flush=True)
    session = open_session(mode="peer", connect=list(att.endpoints), config_file=att.zenoh_config(cfg))
    try:
        bridge = FoxgloveBridge(session, cfg, robot=robot, host=args.host, port=args.port,
                                depth_hz=args.depth_rate)
    except Exception as exc:  # noqa: BLE001 - the port is taken, the host is wrong: say it, do not trace
        session.close()
        print(f"softarm foxglove: cannot serve on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"foxglove: WARNING: serving on {args.host}, reachable from other hosts, without authentication",
              flush=True)
    layout = SHIPPED if SHIPPED.exists() else "the file `softarm foxglove --write-layout FILE` writes"
    print(f"foxglove: serving {bridge.url} — in Foxglove: Open connection → Foxglove WebSocket → {bridge.url}; "
          f"layout: import {layout} (Ctrl-C to stop)", flush=True)
    stop = threading.Event()

    def on_signal(_signum: int, _frame: object) -> None:
        stop.set()

    old = [(s, signal.signal(s, on_signal)) for s in (signal.SIGINT, signal.SIGTERM)]
    t0 = time.monotonic()
    next_note = t0 + 5.0
    try:
        while not stop.is_set():
            now = time.monotonic()
            if args.duration is not None and now - t0 >= args.duration:
                break
            if now >= next_note:
                next_note = now + 10.0
                if not bridge.received:
                    print(f"foxglove: {silence_hint(att, robot, now - t0)}", flush=True)
                elif bridge.topics.camera_problem:
                    print(f"foxglove: {bridge.topics.camera_problem}", flush=True)
            bridge.pump(0.1)
    finally:
        for s, h in old:
            signal.signal(s, h)
        bridge.close()
        session.close()
    per = ", ".join(f"{k} {n}" for k, n in sorted(bridge.counts.items()))
    print(f"foxglove: {bridge.received} samples received in {time.monotonic() - t0:.1f} s; served: {per or 'nothing'}",
          flush=True)
    if not bridge.received:
        print(f"foxglove: {silence_hint(att, robot, time.monotonic() - t0)}", flush=True)
        return 1
    return 0
