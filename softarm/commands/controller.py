"""``softarm controller [--duration S]``: the controller service in real time on the configured bus.

It needs the boards: on a robot PC the real ones (socketcan), locally ``softarm sim plant`` in another
process on a bus both can reach (see docs/control.md: on this machine that is ``udp_multicast`` inside a
network namespace). Telemetry and commands go over Zenoh (``zenoh.listen``/``zenoh.connect``).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds (default: until Ctrl-C / SIGTERM)")
    parser.add_argument("--rate", type=float, default=None, metavar="HZ", help="override loop.rate_hz")
    parser.add_argument("--listen", action="append", default=None, metavar="EP",
                        help="Zenoh endpoint to listen on (overrides zenoh.listen; repeatable)")
    parser.add_argument("--connect", action="append", default=None, metavar="EP",
                        help="Zenoh endpoint to connect to (overrides zenoh.connect; repeatable)")
    parser.add_argument("--no-telemetry", action="store_true", help="run without a Zenoh session")
    parser.add_argument("--status-json", metavar="FILE", default=None,
                        help="write the final status (loop figures, counters) to FILE as JSON")


def run(args: argparse.Namespace) -> int:
    import json
    from dataclasses import replace

    from controller.config import load_config, with_overrides
    from controller.service.realtime import run_service
    from drivers.zenoh_announce import announce, withdraw

    cfg = load_config(args.config)
    if args.duration is not None and args.duration <= 0:
        print(f"softarm controller: --duration {args.duration}: must be > 0 seconds")
        return 2
    if args.rate is not None and not 50.0 <= args.rate <= 2000.0:
        print(f"softarm controller: --rate {args.rate}: must be in [50, 2000] Hz")
        return 2
    z = cfg.zenoh
    if args.listen is not None or args.connect is not None:
        z = replace(z, listen=tuple(args.listen or ()) if args.listen is not None else z.listen,
                    connect=tuple(args.connect or ()) if args.connect is not None else z.connect)
        cfg = with_overrides(cfg, zenoh=z)
    rate = args.rate or cfg.loop.rate_hz
    from softarm.commands.check_config import bus_problems

    bus_bad = bus_problems(cfg, rate)
    if bus_bad:  # the boards' watchdog would trip on the lowest-priority board's starved frames
        for why in bus_bad:
            print(f"softarm controller: refusing to start: {why}")
        return 2
    print(f"controller: {rate:g} Hz on {cfg.bus.interface} '{cfg.bus.channel}', robot '{z.robot}', "
          f"zenoh listen {list(z.listen)} connect {list(z.connect)}", flush=True)
    if cfg.perception.enabled:
        print(f"controller: perception on: camera '{cfg.camera.name}', grid {cfg.perception.grid}^3, C-Force "
              f"'{cfg.cforce.method}' (the arm depth index is built and cached on first use)", flush=True)

    run_path = None

    def started(svc: object) -> None:
        nonlocal run_path
        print("controller: loop started (Ctrl-C to stop)", flush=True)
        if args.no_telemetry or not z.listen:
            return
        eps = " ".join(f"--connect {e}" for e in z.listen)
        try:  # lets softarm monitor / record / foxglove on this host find it without --connect
            run_path = announce(z.robot, "controller", list(z.listen))
            where = f"found by themselves through {run_path}, or"
        except OSError as exc:
            where = f"no run file: {exc};"
        print(f"controller: attach ({where} with): softarm monitor {eps}", flush=True)

    try:
        status = run_service(cfg, duration=args.duration, rate_hz=args.rate, telemetry=not args.no_telemetry,
                             on_started=started)
    finally:
        if run_path is not None:
            withdraw(run_path)
    lp = status["loop"]
    print(f"controller: stopped in state {status['state']} ({status['reason']}); {lp['cycles']} cycles, lateness "
          f"p50/p99/p99.9 {lp['lateness_us']['p50']}/{lp['lateness_us']['p99']}/{lp['lateness_us']['p999']} µs, "
          f"compute p50/p99 {lp['compute_us']['p50']}/{lp['compute_us']['p99']} µs, {lp['overruns']} overruns; "
          f"rt {status['rt']}", flush=True)
    vis = status.get("vision", {})
    if vis.get("attached"):
        per = vis.get("perception", {})
        print(f"controller: perception {int(per.get('frames_processed') or 0)} frames processed, "
              f"{int(per.get('frames_rejected') or 0)} rejected; vision stale at the end: {vis.get('stale')}",
              flush=True)
    if status["state"] == "waiting_for_boards":
        print("controller: no boards answered on the bus. Locally, run `softarm sim plant` on a bus both processes "
              "share (here: udp_multicast inside a network namespace, see docs/control.md).", flush=True)
    if args.status_json:
        with open(args.status_json, "w", encoding="utf-8") as f:
            json.dump(status, f, indent=2)
    return 0
