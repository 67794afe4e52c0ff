"""``softarm sim canhub [--listen HOST:PORT]``: the ``udp_hub`` CAN medium for processes on one host.

Run it first, then ``softarm sim plant`` and ``softarm controller`` with ``bus.interface: udp_hub`` and
``bus.channel`` = the hub's address: the two processes then share one CAN bus without root, a network
namespace or a vcan module. Prints its counters every ``--stats`` seconds; SIGINT/SIGTERM stop it.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", default=None, metavar="HOST:PORT",
                        help="address to bind (default: bus.channel when bus.interface is udp_hub, else "
                             "127.0.0.1:47400; port 0 picks a free one)")
    parser.add_argument("--stats", type=float, default=5.0, metavar="S", help="counter print period (0: never)")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")


def run(args: argparse.Namespace) -> int:
    import json
    import signal
    import threading
    import time

    from controller.config import load_config
    from drivers.can.udp_hub import DEFAULT_HUB, CanHub

    cfg = load_config(args.config)
    listen = args.listen or (cfg.bus.channel if cfg.bus.interface == "udp_hub" else DEFAULT_HUB)
    try:
        hub = CanHub(listen)
    except (ValueError, OSError) as e:
        print(f"softarm sim canhub: --listen {listen}: {e}")
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    hub.start()
    print(f"canhub: listening on {hub.channel} (udp); nodes use bus.interface udp_hub, bus.channel {hub.channel}",
          flush=True)
    t_end = None if args.duration is None else time.monotonic() + args.duration
    t_stats = time.monotonic() + args.stats
    while not stop.wait(0.2):
        now = time.monotonic()
        if t_end is not None and now >= t_end:
            break
        if args.stats > 0 and now >= t_stats:
            t_stats += args.stats
            print(f"canhub: {json.dumps(hub.stats())}", flush=True)
    hub.stop()
    print(f"canhub: stopped: {json.dumps(hub.stats())}", flush=True)
    return 0
