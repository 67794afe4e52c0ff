"""``softarm experiment table1``: paper Table I and Fig. 9-10 (VST strategies, free step and clamped impact)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="output directory (results.json, table1.md, PNGs)")
    parser.add_argument("--strategies", default=None,
                        help="comma-separated subset of MAX,MIN,V-VST,CF-VSTa,CF-VSTb (default: all)")
    parser.add_argument("--grid", type=int, default=32, help="C-space cells per joint axis for the camera's CF-VST")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNGs")
    parser.add_argument("--detector", action="store_true",
                        help="contact observer and reaction on (docs/safety.md); default: the paper's set-up")


def run(args: argparse.Namespace) -> int:
    from controller.config import load_config
    from sim.experiments.table1 import Table1Task, run_table1

    names = args.strategies.split(",") if args.strategies else None
    res = run_table1(args.out, load_config(args.config), Table1Task(grid=args.grid), names, plots=not args.no_plots,
                     progress=print, detector=args.detector)
    print((args.out / "table1.md").read_text(encoding="utf-8"))
    print(f"wrote {args.out / 'results.json'} in {res['wall_s']} s")
    return 0
