"""``softarm experiment fig8``: paper Fig. 8 in the 2-D C-space simulator (moving C-obstacle)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="output directory (results.json, fig8*.png)")
    parser.add_argument("--scenario", type=Path, default=None,
                        help="scenario YAML (default config/scenarios/fig8.yaml)")
    parser.add_argument("--methods", default=None, help="comma-separated C-Force methods (default: the scenario's)")
    parser.add_argument("--sweep", action="store_true",
                        help="also find the critical obstacle speed of F_RS alone per update period (bisection)")


def run(args: argparse.Namespace) -> int:
    from sim.experiments.fig8 import run_fig8

    methods = args.methods.split(",") if args.methods else None
    res = run_fig8(args.out, args.scenario, methods, sweep=args.sweep)
    for name, m in res["methods"].items():
        print(f"{name:4s} collided={m['collided']!s:5s} t_target={m['time_to_target_s']} "
              f"min_clearance={m['min_clearance']:.3f} path={m['path_length']:.3f} smoothness={m['smoothness']:.0f}")
    for p in res.get("sweep", {}).get("points", []):
        print(f"dt={p['update_period_s']:.3f} s critical speed {p['critical_speed']:.3f} rad/s"
              + (" (saturated)" if p["saturated"] else ""))
    print(f"wrote {args.out / 'results.json'}")
    return 0
