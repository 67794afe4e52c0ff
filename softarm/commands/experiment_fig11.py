"""``softarm experiment fig11``: paper Fig. 11: the arm through targets in a 3-D C-space, injected C-obstacle."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="output directory (results.json, fig11.png)")
    parser.add_argument("--method", default="md", help="C-Force method (rs, cog, rel, md, pd)")


def run(args: argparse.Namespace) -> int:
    from controller.config import load_config
    from sim.experiments.fig11 import Fig11Scenario, run_fig11

    res = run_fig11(args.out, load_config(args.config), Fig11Scenario(method=args.method), progress=print)
    print(f"wrote {args.out / 'results.json'} in {res['wall_s']} s")
    return 0
