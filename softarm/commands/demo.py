"""``softarm demo [--out DIR] [--duration S]``: the whole simulated system, a report and plots."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo-out", metavar="DIR", help="output directory (default demo-out)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated-time budget; targets that do not fit are skipped (default: all)")
    parser.add_argument("--fast", action="store_true",
                        help="do not pace to the wall clock (faster; loop lateness then means nothing)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from controller.config import load_config
    from sim.demo import run_demo

    if args.duration is not None and args.duration <= 0:
        print(f"softarm demo: --duration {args.duration}: must be > 0 seconds")
        return 2
    cfg = load_config(args.config)
    out = Path(args.out)
    s = run_demo(cfg, out, duration=args.duration, paced=not args.fast)
    lp = s["loop"]
    print(f"demo: {len(s['targets'])} targets, all reached: {s['all_reached']}; loop {lp['rate_hz']:g} Hz lateness "
          f"p99 {lp['lateness_us']['p99']} µs, {lp['overruns']} overruns; telemetry received "
          f"{s['telemetry']['received_state']}/{s['telemetry']['published']}; wrote {out}/summary.json, "
          f"{out}/report.md and plots in {s['wall_time_s']} s")
    return 0 if s["all_reached"] else 1
