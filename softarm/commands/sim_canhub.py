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
    parser.add_argument("--ideal", action="store_true",
                        help="forward at once in arrival order (no bit timing, no arbitration) instead of "
                             "behaving like a bus at bus.bitrate")
    parser.add_argument("--fd", action="store_true",
                        help="carry CAN FD frames (data phase at bus.fd_data_bitrate; implied by bus.fd)")
    parser.add_argument("--bit-error-rate", type=float, default=0.0, metavar="BER",
                        help="corrupt each bit with this probability (the frame is retransmitted; counted)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the bit-error injection")
    parser.add_argument("--log", default=None, metavar="FILE",
                        help="write every frame, stamped with its time on the wire (CLOCK_MONOTONIC s), to FILE "
                             "at exit (.asc, .blf, .log, .csv: python-can's formats; at most --log-max frames)")
    parser.add_argument("--log-max", type=int, default=2_000_000, metavar="N",
                        help="--log keeps the first N frames (default 2000000); later ones are counted, not kept")


def run(args: argparse.Namespace) -> int:
    import json
    import signal
    import threading
    import time

    from controller.config import load_config
    from drivers.can.udp_hub import DEFAULT_HUB, CanHub

    cfg = load_config(args.config)
    listen = args.listen or (cfg.bus.channel if cfg.bus.interface == "udp_hub" else DEFAULT_HUB)
    fd = args.fd or cfg.bus.fd
    try:
        hub = CanHub(listen, bitrate=None if args.ideal else cfg.bus.bitrate,
                     fd_data_bitrate=cfg.bus.fd_data_bitrate if fd else None,
                     bit_error_rate=args.bit_error_rate, seed=args.seed, capture=args.log_max if args.log else 0)
    except (ValueError, OSError) as e:
        print(f"softarm sim canhub: --listen {listen}: {e}")
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    hub.start()
    mode = "ideal (arrival order, no bit timing)" if args.ideal else (
        f"a {cfg.bus.bitrate // 1000} kbit/s {'CAN FD' if fd else 'classic CAN'} bus"
        + (f", bit error rate {args.bit_error_rate:g}" if args.bit_error_rate else ""))
    print(f"canhub: listening on {hub.channel} (udp); nodes use bus.interface udp_hub, bus.channel {hub.channel}; "
          f"medium: {mode}", flush=True)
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
    if args.log:
        import can

        with can.Logger(args.log) as logger:
            for m in hub.captured_messages():
                logger.on_message_received(m)
        print(f"canhub: {len(hub.captured)} frames written to {args.log}"
              + (f", {hub.capture_dropped} past --log-max not written" if hub.capture_dropped else ""), flush=True)
    print(f"canhub: stopped: {json.dumps(hub.stats())}", flush=True)
    return 0
