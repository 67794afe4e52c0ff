"""``softarm experiment strike``: the fast hand strike at 1.2 and 2 m/s against its physical bound."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="output directory (results.json, strike.md)")
    parser.add_argument("--grid", type=int, default=24, help="C-space cells per joint axis")
    parser.add_argument("--speeds", default="1.2,2.0", help="comma-separated hand speeds (m/s)")


def run(args: argparse.Namespace) -> int:
    from controller.config import load_config
    from sim.experiments.strike import run_strike

    res = run_strike(args.out, load_config(args.config), grid=args.grid,
                     speeds=tuple(float(x) for x in args.speeds.split(",")), progress=print)
    print((args.out / "strike.md").read_text(encoding="utf-8"))
    print(f"wrote {args.out / 'results.json'} in {res['wall_s']} s")
    return 0
