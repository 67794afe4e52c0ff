"""``softarm precompute``: build (or check) the cached arm depth index for C-obstacle mapping."""

from __future__ import annotations

import argparse
import functools
import sys
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--force", action="store_true", help="rebuild even when the cache is valid")
    parser.add_argument("--grid", type=int, default=None, help="override perception.grid")


def _bar(done: int, total: int, t0: float) -> None:
    frac = done / max(total, 1)
    n = int(40 * frac)
    sys.stderr.write(f"\r[{'#' * n}{'.' * (40 - n)}] {100 * frac:5.1f} %  {time.perf_counter() - t0:5.1f} s")
    if done >= total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from controller.config import load_config
    from controller.perception.precompute import cache_path, load_or_build

    cfg = load_config(args.config)
    if args.grid:
        cfg = replace(cfg, perception=replace(cfg.perception, grid=args.grid))
    for cam in cfg.cameras:  # one index per camera (its own pose and intrinsics)
        t0 = time.perf_counter()
        index = load_or_build(cfg, functools.partial(_bar, t0=t0), force=args.force, camera=cam,
                              say=lambda m: print(f"softarm precompute: {m}", file=sys.stderr))
        print(f"{cache_path(cfg, cam)}: grid {index.grid}^3, {index.width}x{index.height}, {index.entries} entries, "
              f"{index.nbytes / 1e6:.1f} MB, ready in {time.perf_counter() - t0:.1f} s")
    return 0
