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
    parser.add_argument("--perturbed", action="store_true",
                        help="with the detector, on the nominal and nine perturbed plants (masses, muscle force, "
                             "valve lag, camera latency; controller nominal): OUT/<plant>/, OUT/perturbed.md/.png")


def run(args: argparse.Namespace) -> int:
    from controller.config import load_config
    from sim.experiments.table1 import Table1Task, run_table1

    names = args.strategies.split(",") if args.strategies else None
    if args.perturbed:
        from sim.experiments.table1_perturbed import run_table1_perturbed

        doc = run_table1_perturbed(args.out, load_config(args.config), Table1Task(grid=args.grid), progress=print)
        print((args.out / "perturbed.md").read_text(encoding="utf-8"))
        print(f"wrote {args.out / 'perturbed.json'} in {doc['wall_s']} s")
        return 0
    res = run_table1(args.out, load_config(args.config), Table1Task(grid=args.grid), names, plots=not args.no_plots,
                     progress=print, detector=args.detector)
    print((args.out / "table1.md").read_text(encoding="utf-8"))
    print(f"wrote {args.out / 'results.json'} in {res['wall_s']} s")
    return 0
