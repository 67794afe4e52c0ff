"""``softarm experiment fig7``: paper Fig. 7 in the 2-D C-space simulator (static C-obstacle)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="output directory (results.json, fig7.png)")
    parser.add_argument("--scenario", type=Path, default=None,
                        help="scenario YAML (default config/scenarios/fig7.yaml)")
    parser.add_argument("--methods", default=None, help="comma-separated C-Force methods (default: the scenario's)")


def run(args: argparse.Namespace) -> int:
    from sim.experiments.fig7 import run_fig7

    methods = args.methods.split(",") if args.methods else None
    res = run_fig7(args.out, args.scenario, methods)
    for name, m in res["methods"].items():
        print(f"{name:4s} collided={m['collided']!s:5s} t_target={m['time_to_target_s']} "
              f"min_clearance={m['min_clearance']:.3f} path={m['path_length']:.3f} smoothness={m['smoothness']:.0f}")
    print(f"wrote {args.out / 'results.json'}")
    return 0
