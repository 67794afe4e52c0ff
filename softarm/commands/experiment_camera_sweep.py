"""``softarm experiment camera-sweep``: hand contacts against the camera's rate x latency on fixed suite seeds."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="output directory (sweep.json, sweep.md, sweep.png)")
    parser.add_argument("--seeds", type=int, default=30, help="the first N suite seeds with a 0.5-2 m/s hand")
    parser.add_argument("--grid", type=int, default=24, help="C-space cells per joint axis")
    parser.add_argument("--rates", default="30,60,90", help="comma-separated camera rates (Hz)")
    parser.add_argument("--latencies", default="60,30,15", help="comma-separated camera latencies (ms)")
    parser.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    parser.add_argument("--params", type=Path, default=None,
                        help="YAML config snippet set over every run (e.g. safety: {ssm: true}), as for the suite")


def run(args: argparse.Namespace) -> int:
    import sys

    from controller.config import load_config
    from sim.experiments.camera_sweep import run_camera_sweep

    params = None
    if args.params is not None:
        import yaml

        from sim.experiments.tune import TuneError, params_from_snippet

        try:
            params = params_from_snippet(yaml.safe_load(args.params.read_text(encoding="utf-8")), str(args.params))
        except (OSError, yaml.YAMLError, TuneError) as exc:
            print(f"softarm experiment camera-sweep: --params: {exc}", file=sys.stderr)
            return 2
    res = run_camera_sweep(args.out, load_config(args.config), seeds=args.seeds, grid=args.grid,
                           rates_hz=[float(x) for x in args.rates.split(",")],
                           latencies_ms=[float(x) for x in args.latencies.split(",")], workers=args.workers,
                           params=params, progress=print)
    print((args.out / "sweep.md").read_text(encoding="utf-8"))
    print(f"wrote {args.out / 'sweep.json'} in {res['wall_s']} s")
    return 0
