"""Per-cycle cost of every C-Force method at a 1 kHz loop, 32^3 and 64^3 C-space grids.

An ellipsoid C-obstacle (a person beside the arm, ~5 % of the C-space) sways at 0.5 Hz and is re-rasterised
at 30 Hz; q moves slowly 0.05-0.25 rad from its boundary, so a few hundred to a few thousand cells are within
the radius. Reported per method: the per-cycle call with the snapshot already
prepared (what the loop pays when perception calls ``prepare``), the per-snapshot ``prepare`` cost, and the
worst cycle when the loop prepares lazily itself. Wall-clock percentiles include preemption by other
processes on a busy machine; ``cpu_*`` (thread CPU time per call) is the compute cost itself.
Writes benchmarks/cforce.json.

    /tmp/venv/bin/python benchmarks/bench_cforce.py [--cycles 2000]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from controller.cforce import make_cforce, neighbourhood
from controller.config.cforce import CForceConfig
from controller.perception.cobstacle import CObstacleSnapshot, grid_axes

RATE_HZ = 1000.0
CAMERA_HZ = 30.0


def ellipsoid(axes: tuple[np.ndarray, ...], centre: np.ndarray, semi: np.ndarray, t: float, seq: int
              ) -> CObstacleSnapshot:
    g = np.meshgrid(*axes, indexing="ij")
    r = sum(((gi - c) / s) ** 2 for gi, c, s in zip(g, centre, semi, strict=True))
    return CObstacleSnapshot(np.ascontiguousarray(r <= 1.0), axes, stamp=t, seq=seq)


def pct(a: list[float], p: float) -> float:
    return float(np.percentile(np.asarray(a), p))


def bench(grid: int, method: str, cycles: int) -> dict[str, float]:
    axes = grid_axes([1.0, 1.0, 1.0], grid)
    semi = np.array([0.3, 0.5, 0.8])
    c0 = np.array([0.45, 0.1, 0.0])
    frames = int(np.ceil(cycles / RATE_HZ * CAMERA_HZ)) + 1
    sway = [np.array([0.1 * np.sin(np.pi * k / CAMERA_HZ), 0.0, 0.0]) for k in range(frames)]
    snaps = [ellipsoid(axes, c0 + sway[k], semi, k / CAMERA_HZ, k) for k in range(frames)]
    cfg = CForceConfig(method=method)
    out: dict[str, list[float]] = {"cycle": [], "cpu": [], "prepare": [], "lazy": []}
    near_cells = []
    for mode in ("prepared", "lazy"):
        cf = make_cforce(cfg)
        for i in range(cycles):
            t = i / RATE_HZ
            k = int(t * CAMERA_HZ)
            s = snaps[k]
            q = np.array([-0.05 * t, 0.0, 0.1 * np.sin(t)])
            qd = np.array([-0.05, 0.0, 0.1 * np.cos(t)])
            if mode == "prepared":
                t0 = time.perf_counter_ns()
                cf.prepare(s)
                c1 = time.thread_time_ns()
                t1 = time.perf_counter_ns()
                cf(s, q, qd, t)
                t2 = time.perf_counter_ns()
                out["cpu"].append((time.thread_time_ns() - c1) / 1e3)
                out["cycle"].append((t2 - t1) / 1e3)
                if i == 0 or int((i - 1) / RATE_HZ * CAMERA_HZ) != k:
                    out["prepare"].append((t1 - t0) / 1e3)
                    near_cells.append(neighbourhood(s, q, cfg.radius_rad).count)
            else:
                t1 = time.perf_counter_ns()
                cf(s, q, qd, t)
                out["lazy"].append((time.perf_counter_ns() - t1) / 1e3)
    return {
        "cycle_p50_us": pct(out["cycle"], 50), "cycle_p99_us": pct(out["cycle"], 99),
        "cycle_max_us": max(out["cycle"]),
        "cpu_p50_us": pct(out["cpu"], 50), "cpu_p99_us": pct(out["cpu"], 99),
        "prepare_p50_us": pct(out["prepare"], 50), "prepare_max_us": max(out["prepare"]),
        "lazy_cycle_p99_us": pct(out["lazy"], 99), "lazy_cycle_max_us": max(out["lazy"]),
        "cells_within_radius_mean": float(np.mean(near_cells)),
        "grid_occupied_fraction": float(snaps[0].occupied.mean()),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cycles", type=int, default=2000)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("cforce.json"))
    args = ap.parse_args()
    res: dict[str, object] = {
        "what": "per-cycle C-Force cost at 1 kHz; 30 Hz snapshots of a swaying ellipsoid 0.05-0.25 rad from q",
        "radius_rad": CForceConfig().radius_rad, "cycles": args.cycles,
        "machine": f"{platform.processor() or platform.machine()}, python {platform.python_version()}",
        "command": "/tmp/venv/bin/python benchmarks/bench_cforce.py",
        "load_average_1min_before": os.getloadavg()[0], "grids": {},
    }
    for grid in (32, 64):
        per = {}
        for method in ("rs", "cog", "rel", "md", "pd"):
            per[method] = bench(grid, method, args.cycles)
            r = per[method]
            print(f"{grid}^3 {method:3s} cycle p50 {r['cycle_p50_us']:6.1f} p99 {r['cycle_p99_us']:6.1f} us "
                  f"(cpu p50 {r['cpu_p50_us']:5.1f} p99 {r['cpu_p99_us']:6.1f}) | "
                  f"prepare p50 {r['prepare_p50_us']:7.1f} us | lazy p99 {r['lazy_cycle_p99_us']:6.1f} "
                  f"max {r['lazy_cycle_max_us']:7.1f} us | near cells {r['cells_within_radius_mean']:.0f}")
        res["grids"][f"{grid}^3"] = per  # type: ignore[index]
    res["load_average_1min_after"] = os.getloadavg()[0]
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
