"""``softarm experiment suite``: randomised hand approaches per C-Force method x stiffness policy."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="output directory (results.json, summary.md)")
    parser.add_argument("--seeds", type=int, default=20, help="number of scenarios (seeds first-seed..)")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--methods", default="md,pd", help="comma-separated C-Force methods")
    parser.add_argument("--policies", default="MAX,CF-VST,combined", help="comma-separated stiffness policies")
    parser.add_argument("--grid", type=int, default=24, help="C-space cells per joint axis")
    parser.add_argument("--workers", type=int, default=2, help="spawned worker processes (1: in this process)")


def run(args: argparse.Namespace) -> int:
    from controller.config import load_config
    from sim.experiments.suite import run_suite

    res = run_suite(args.out, args.seeds, load_config(args.config), first_seed=args.first_seed,
                    methods=args.methods.split(","), policies=args.policies.split(","), grid=args.grid,
                    workers=args.workers, progress=print)
    print((args.out / "summary.md").read_text(encoding="utf-8"))
    print(f"wrote {args.out / 'results.json'} in {res['wall_s']} s")
    return 0
