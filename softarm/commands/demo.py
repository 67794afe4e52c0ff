"""``softarm demo [--out DIR] [--duration S]``: the whole simulated system, a report and plots."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo-out", metavar="DIR", help="output directory (default demo-out)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated-time budget; targets that do not fit are skipped (default: all)")
    parser.add_argument("--fast", action="store_true",
                        help="lockstep: do not pace to the wall clock (faster; loop lateness then means nothing)")
    parser.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep",
                        help="lockstep: five targets, plant + controller in one process on simulated time paced to "
                             "the wall clock; realtime: the Fig. 12 hand scenario in real time across processes "
                             "(plant, camera, controller, monitor)")
    parser.add_argument("--processes", choices=["auto", "netns", "threads"], default="auto",
                        help="realtime: netns (root: every part its own process, CAN over udp_multicast in a "
                             "namespace made for the run), threads (plant + controller in one process on the "
                             "virtual bus), auto (netns where possible)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from controller.config import load_config
    from sim.demo import run_demo

    if args.duration is not None and args.duration <= 0:
        print(f"softarm demo: --duration {args.duration}: must be > 0 seconds")
        return 2
    cfg = load_config(args.config)
    out = Path(args.out)
    if args.mode == "realtime":
        from sim.demo_realtime import run_realtime_demo

        r = run_realtime_demo(cfg, out, processes=args.processes)
        h = r["hand"]
        print(f"demo: {r['mode']}: {len(r['targets'])} targets, all reached: {r['all_reached']}; hand min clearance "
              f"{h['min_clearance_m']} m, contact {h['contact']}, peak {h['peak_force_n']:.1f} N, ISO ok "
              f"{h['within_iso']}; telemetry {r['telemetry']['received_state']} state samples; wrote "
              f"{out}/summary.json, {out}/report.md and plots in {r['wall_time_s']} s")
        return 0 if r["all_reached"] and r["director"]["ok"] else 1
    s = run_demo(cfg, out, duration=args.duration, paced=not args.fast)
    lp = s["loop"]
    print(f"demo: {len(s['targets'])} targets, all reached: {s['all_reached']}; loop {lp['rate_hz']:g} Hz lateness "
          f"p99 {lp['lateness_us']['p99']} µs, {lp['overruns']} overruns; telemetry received "
          f"{s['telemetry']['received_state']}/{s['telemetry']['published']}; wrote {out}/summary.json, "
          f"{out}/report.md and plots in {s['wall_time_s']} s")
    return 0 if s["all_reached"] else 1
