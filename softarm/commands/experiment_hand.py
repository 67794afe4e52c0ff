"""``softarm experiment hand``: paper Fig. 12: a simulated hand seen only through the simulated depth camera."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="output directory (results.json, fig12_*.png)")
    parser.add_argument("--method", default="md", help="C-Force method (rs, cog, rel, md, pd)")
    parser.add_argument("--grid", type=int, default=32, help="C-space cells per joint axis")
    parser.add_argument("--cases", default=None, help="comma-separated subset of slow,fast")
    parser.add_argument("--policies", default=None, help="comma-separated subset of MAX,CF-VST,combined")
    parser.add_argument("--camera-kill-before", type=float, default=None, metavar="S",
                        help="run each case twice: camera working, and killed S s before its closest approach "
                             "(the vision-lost fallback); plots camera_kill_<case>.png")
    parser.add_argument("--suite-seeds", default=None, metavar="LIST",
                        help="comma-separated suite seeds whose scenarios are run as cases (seed<N>)")


def run(args: argparse.Namespace) -> int:
    from controller.config import load_config
    from sim.experiments.hand import run_hand_experiment

    res = run_hand_experiment(args.out, load_config(args.config), method=args.method, grid=args.grid,
                              cases=args.cases.split(",") if args.cases else None,
                              policies=args.policies.split(",") if args.policies else None, progress=print,
                              camera_kill_before_s=args.camera_kill_before,
                              suite_seeds=[int(x) for x in args.suite_seeds.split(",")] if args.suite_seeds else None)
    print(f"wrote {args.out / 'results.json'} in {res['wall_s']} s")
    return 0
