"""``softarm record --out FILE.mcap``: every telemetry key of a robot (optionally depth frames) to MCAP.

Channels carry JSON with a JSON Schema per key (softarm/clients/mcap_schemas.py), so Foxglove opens the file
and plots any field. The file is flushed every ``--flush`` seconds: a recorder that is killed leaves a
file whose flushed part is readable (``softarm record --recover KILLED.mcap --out FIXED.mcap`` gives it
its index back). Stop with Ctrl-C / SIGTERM or ``--duration``. Does not listen by default (a robot config
that makes the controller listen would otherwise clash with it); the endpoints are those of
``softarm.clients.attach.resolve`` (``--connect``, an explicit ``--config``, a running demo's run file, the
built-in ``zenoh.connect``), and the first line says which and why.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", metavar="FILE.mcap", required=True, help="output file (overwritten)")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    parser.add_argument("--connect", action="append", default=None, metavar="EP",
                        help="Zenoh endpoint to connect to, repeatable (default: what a running demo or "
                             "controller announced on this host, else zenoh.connect of the config)")
    parser.add_argument("--listen", action="append", default=None, metavar="EP",
                        help="Zenoh endpoint to listen on (default: none)")
    parser.add_argument("--robot", default=None, help="robot name in the keys (default zenoh.robot)")
    parser.add_argument("--depth", action="store_true", help="also record depth frames (foxglove.RawImage)")
    parser.add_argument("--zenoh-config", metavar="FILE", default=None,
                        help="Zenoh JSON5 (credentials, TLS; default zenoh.config_file)")
    parser.add_argument("--flush", type=float, default=1.0, metavar="S",
                        help="finish a chunk and flush the file this often (what a kill can lose)")
    parser.add_argument("--no-foxglove", action="store_true",
                        help="record only the Zenoh samples, not the Foxglove view's topics (scene, C-obstacle "
                             "slice, safety plots, supervisor log; docs/foxglove.md) derived from them")
    parser.add_argument("--recover", metavar="SRC.mcap", default=None,
                        help="instead of recording: rewrite the readable part of SRC into --out, finished")


def run(args: argparse.Namespace) -> int:
    import signal
    import socket
    import threading
    import time

    from controller.config import load_config
    from softarm.clients.recorder import McapRecorder, ZenohCapture, recover

    if args.recover:
        n = recover(args.recover, args.out)
        print(f"record: {n} messages recovered from {args.recover} into {args.out}", flush=True)
        return 0
    if args.duration is not None and args.duration <= 0:
        print(f"softarm record: --duration {args.duration}: must be > 0 seconds")
        return 2
    if not 0.05 <= args.flush <= 60.0:
        print(f"softarm record: --flush {args.flush}: must be in [0.05, 60] s")
        return 2
    cfg = load_config(args.config)
    z = cfg.zenoh
    robot = args.robot or z.robot
    from drivers.zenoh_session import open_session
    from softarm.clients.attach import resolve, silence_hint

    att = resolve(args.connect, args.config, cfg)
    connect = att.endpoints
    listen = tuple(args.listen or ())
    session = open_session(mode=z.mode, listen=listen, connect=connect,
                           config_file=att.zenoh_config(cfg, args.zenoh_config))
    rec = McapRecorder(args.out, flush_s=args.flush, metadata={
        "robot": robot, "host": socket.gethostname(), "started_unix": f"{time.time():.3f}",
        "connect": ",".join(connect), "depth": str(bool(args.depth)).lower()})
    topics = None
    if not args.no_foxglove:
        from softarm.clients.foxglove_topics import FoxgloveTopics

        topics = FoxgloveTopics(cfg, robot)
    cap = ZenohCapture(session, robot, rec, depth=args.depth, topics=topics)
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    old = [(s, signal.signal(s, on_signal)) for s in (signal.SIGINT, signal.SIGTERM)]
    print(f"record: softarm/{robot}/** to {args.out} (Ctrl-C to stop); {att.describe()}", flush=True)
    t0 = time.monotonic()
    next_hint = t0 + 5.0
    try:
        while not stop.is_set():
            now = time.monotonic()
            if args.duration is not None and now - t0 >= args.duration:
                break
            if now >= next_hint and not rec.counts:
                next_hint = now + 10.0
                print(f"record: {silence_hint(att, robot, now - t0)}", flush=True)
            cap.pump(0.1)
    finally:
        for s, h in old:
            signal.signal(s, h)
        cap.close()
        rec.close()
        session.close()
    total = sum(rec.counts.values())
    per = ", ".join(f"{k} {n}" for k, n in sorted(rec.counts.items()))
    print(f"record: {total} messages in {time.monotonic() - t0:.1f} s to {args.out} ({per or 'none'}); "
          f"{rec.raw} not JSON objects, {cap.skipped_depth} depth frames skipped", flush=True)
    if not total:
        print(f"record: {silence_hint(att, robot, time.monotonic() - t0)}; {args.out} holds no messages",
              flush=True)
        return 1
    return 0
