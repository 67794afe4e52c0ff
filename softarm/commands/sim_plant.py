"""``softarm sim plant [--duration S] [--log FILE]``: the simulated boards and the pymunk SoftArm on the
configured CAN bus, in real time, answering a controller exactly as the hardware would."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds of wall-clock time (default: run until Ctrl-C)")
    parser.add_argument("--log", metavar="FILE", default=None,
                        help="record every frame on the bus; format by extension: .asc, .blf, .log, .csv")
    parser.add_argument("--fault-listen", action="append", default=None, metavar="EP",
                        help="accept fault-injection commands on Zenoh key softarm/<robot>/sim/fault, listening "
                             "on EP (e.g. tcp/127.0.0.1:7448; repeatable; docs/faults.md)")
    parser.add_argument("--fault-connect", action="append", default=None, metavar="EP",
                        help="as --fault-listen, connecting to EP instead")


def run(args: argparse.Namespace) -> int:
    from controller.config import load_config
    from sim.boards.realtime import LOG_SUFFIXES, run_realtime

    cfg = load_config(args.config)
    if args.duration is not None and args.duration <= 0:
        print(f"softarm sim plant: --duration {args.duration}: must be > 0 seconds")
        return 2
    if args.log is not None and not any(args.log.lower().endswith(s) for s in LOG_SUFFIXES):
        print(f"softarm sim plant: --log {args.log}: use one of {', '.join(LOG_SUFFIXES)}")
        return 2
    print(f"sim plant: boards {[v.node_id for v in cfg.boards.valve]} + encoder {cfg.boards.encoder_node_id} "
          f"on {cfg.bus.interface} '{cfg.bus.channel}', physics {cfg.plant.physics_rate_hz:g} Hz"
          + (f", logging to {args.log}" if args.log else ""), flush=True)
    setup = None
    if args.fault_listen or args.fault_connect:
        from sim.faults.control import fault_setup

        setup = fault_setup(cfg.zenoh.robot, args.fault_listen or [], args.fault_connect or [])
    import sys

    sys.setswitchinterval(2e-4)  # as the demo's plant: the board thread gets the GIL back from the physics
    s = run_realtime(cfg, duration=args.duration, log_path=args.log, setup=setup)  # within a fraction of a ms
    print(f"sim plant: {s.wall_s:.2f} s wall, plant time {s.plant_time_s:.2f} s, {s.plant_steps} plant steps "
          f"({s.plant_stalls} stalls), {s.frames_handled} frames handled, board counters {s.board_counters}")
    return 0
