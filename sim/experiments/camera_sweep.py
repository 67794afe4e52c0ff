"""Contacts against the camera's rate and latency: where does a faster camera stop helping (docs/experiments.md)?

A fixed subset of the suite's seeds (the first ``seeds`` whose hand moves at 0.5-2 m/s, ``draw_scenario``) runs
with the shipped safety set-up (md, CF-VST, contact detection and reaction) for every camera rate x latency
(default 30/60/90 Hz x 60/30/15 ms); the simulated camera and the controller both take the swept figures.
Per cell: contacts, contacts by hand-speed bin, peak force, share within ISO/TS 15066, reached. The warning a
camera gives is at best distance / speed minus its latency and one frame period, so past some rate and
latency the fast hands' contacts no longer fall: that is where physics (the arm's speed away, the valves'
lag, the hand's momentum), not the sensor, bounds the result.
Output: ``OUT/sweep.json``, ``OUT/sweep.md``, ``OUT/sweep.png``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controller.config import Config, load_config
from controller.control.arm_model import ArmModel
from sim.experiments.arm_common import write_json
from sim.experiments.executors import LocalExecutor, RunJob
from sim.experiments.hand_scenario import HandScenario
from sim.experiments.suite import draw_scenario
from sim.runners.vision_lockstep import build_index, experiment_config

RATES_HZ = (30.0, 60.0, 90.0)
LATENCIES_MS = (60.0, 30.0, 15.0)
SPEED_BINS = ((0.5, 1.0), (1.0, 1.5), (1.5, 2.01))


def sweep_scenarios(n: int, arm: ArmModel, lo_mps: float = 0.5, hi_mps: float = 2.0,
                    duration_s: float = 5.0, max_seed: int = 10000) -> list[HandScenario]:
    """The first ``n`` suite approaches (seeds from 0 up) whose hand speed is within [lo_mps, hi_mps]."""
    base = HandScenario(t_move_s=0.4, duration_s=duration_s)
    out: list[HandScenario] = []
    for seed in range(max_seed):
        sc = draw_scenario(seed, arm, base)
        if lo_mps <= sc.speed_mps <= hi_mps:
            out.append(sc)
            if len(out) == n:
                break
    return out


def run_camera_sweep(out_dir: Path, cfg: Config | None = None, *, seeds: int = 30, grid: int = 24,
                     rates_hz: Sequence[float] = RATES_HZ, latencies_ms: Sequence[float] = LATENCIES_MS,
                     workers: int = 1, params: Mapping[str, Any] | None = None,
                     progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """``params``: dotted config keys over the sweep's own (contact detection on) for every run, e.g. the SSM
    switches; the camera keys are the sweep's."""
    cfg = experiment_config(cfg or load_config(), grid=grid)
    arm = ArmModel.from_config(cfg.robot)
    scenarios = sweep_scenarios(seeds, arm)
    speeds = {sc.seed: sc.speed_mps for sc in scenarios}
    t_wall = time.perf_counter()
    build_index(cfg)
    ex = LocalExecutor(workers)
    cells: list[dict[str, Any]] = []
    try:
        for rate in rates_hz:
            for lat in latencies_ms:
                keys = {"safety.contact_detection": True, **(params or {}), "camera.latency_ms": float(lat),
                        "camera.rate_hz": float(rate)}
                jobs = [RunJob(sc, "md", "CF-VST", tuple(sorted(keys.items()))) for sc in scenarios]
                t0 = time.perf_counter()
                rows = []
                for o in ex.run(cfg, jobs):
                    if o.row is None:
                        raise RuntimeError(f"sweep run failed ({rate} Hz, {lat} ms, seed {o.job.scenario.seed}): "
                                           f"{o.error}")
                    rows.append(o.row)
                cell = cell_summary(rate, lat, rows, speeds)
                cell["wall_s"] = round(time.perf_counter() - t0, 1)
                cells.append(cell)
                if progress:
                    progress(f"{rate:g} Hz / {lat:g} ms: {cell['contacts']}/{cell['runs']} contacts, by bin "
                             f"{cell['contacts_by_bin']}, within ISO {100 * cell['share_within_iso']:.0f} % "
                             f"({cell['wall_s']} s)")
    finally:
        ex.close()
    doc = {"experiment": "camera_sweep", "grid": grid, "params": dict(sorted((params or {}).items())),
           "seeds": sorted(speeds), "speeds_mps": speeds,
           "rates_hz": list(rates_hz), "latencies_ms": list(latencies_ms), "cells": cells,
           "wall_s": round(time.perf_counter() - t_wall, 1)}
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "sweep.json", doc)
    (out_dir / "sweep.md").write_text(sweep_markdown(doc), encoding="utf-8")
    plot_sweep(doc, out_dir / "sweep.png")
    return doc


def _bin(v: float) -> str:
    for lo, hi in SPEED_BINS:
        if lo <= v < hi:
            return f"{lo:g}-{min(hi, 2.0):g}"
    return "other"


def cell_summary(rate: float, lat: float, rows: list[dict[str, Any]], speeds: dict[int, float]) -> dict[str, Any]:
    bins = {_bin(lo): [0, 0] for lo, _hi in SPEED_BINS}
    for r in rows:
        b = bins.setdefault(_bin(speeds[r["seed"]]), [0, 0])
        b[0] += int(bool(r["contact"]))
        b[1] += 1
    peaks = [r["peak_force_n"] for r in rows if r["contact"]]
    ttt = [r["time_to_target_s"] for r in rows if r["time_to_target_s"] is not None]
    contacts = sum(int(bool(r["contact"])) for r in rows)
    return {"rate_hz": rate, "latency_ms": lat, "runs": len(rows), "contacts": contacts,
            "contacts_by_bin": {k: f"{c}/{n}" for k, (c, n) in bins.items()},
            "contact_seeds": sorted(r["seed"] for r in rows if r["contact"]),
            "peak_force_n_mean_in_contact": float(np.mean(peaks)) if peaks else None,
            "peak_force_n_max": max(peaks) if peaks else 0.0,
            "share_within_iso": sum(bool(r["within_iso"]) for r in rows) / max(1, len(rows)),
            "share_reached": len(ttt) / max(1, len(rows)),
            "time_to_target_s_median": float(np.median(ttt)) if ttt else None}


def sweep_markdown(doc: dict[str, Any]) -> str:
    lines = [f"Seeds {doc['seeds']} (hands 0.5-2 m/s), md / CF-VST + contact detection, grid {doc['grid']}^3"
             + (f", params {doc['params']}" if doc.get("params") else "") + ".", "",
             "| rate Hz | latency ms | contacts | by speed bin (m/s) | peak N mean / max | within ISO | reached |",
             "|---|---|---|---|---|---|---|"]
    for c in doc["cells"]:
        bins = ", ".join(f"{k}: {v}" for k, v in c["contacts_by_bin"].items())
        mean = "-" if c["peak_force_n_mean_in_contact"] is None else f"{c['peak_force_n_mean_in_contact']:.0f}"
        lines.append(f"| {c['rate_hz']:g} | {c['latency_ms']:g} | {c['contacts']}/{c['runs']} | {bins} | "
                     f"{mean} / {c['peak_force_n_max']:.0f} | {100 * c['share_within_iso']:.0f} % | "
                     f"{100 * c['share_reached']:.0f} % |")
    return "\n".join(lines) + "\n"


def plot_sweep(doc: dict[str, Any], out: Path) -> None:
    """Contacts per cell (rate x latency) as a heat map, and contacts against the best-case warning lost to
    the camera (latency + one frame period)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rates, lats = doc["rates_hz"], doc["latencies_ms"]
    grid = np.full((len(rates), len(lats)), np.nan)
    for c in doc["cells"]:
        grid[rates.index(c["rate_hz"]), lats.index(c["latency_ms"])] = c["contacts"]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    runs = doc["cells"][0]["runs"]
    im = ax.imshow(grid, cmap="Reds", origin="lower", vmin=0, vmax=max(1, runs // 2))
    for i in range(len(rates)):
        for j in range(len(lats)):
            dark = grid[i, j] > 0.6 * max(1, runs // 2)
            ax.text(j, i, f"{grid[i, j]:.0f}", ha="center", va="center", fontsize=10,
                    color="white" if dark else "black")
    ax.set_xticks(range(len(lats)), [f"{v:g} ms" for v in lats])
    ax.set_yticks(range(len(rates)), [f"{v:g} Hz" for v in rates])
    ax.set_title(f"contacts of {runs} runs (hands 0.5-2 m/s)")
    fig.colorbar(im, ax=ax, shrink=0.8)
    dead = [c["latency_ms"] + 1e3 / c["rate_hz"] for c in doc["cells"]]
    ax2.scatter(dead, [c["contacts"] for c in doc["cells"]], color="tab:red")
    for c, x in zip(doc["cells"], dead, strict=True):
        ax2.annotate(f"{c['rate_hz']:g}/{c['latency_ms']:g}", (x, c["contacts"]), fontsize=7,
                     textcoords="offset points", xytext=(3, 3))
    ax2.set_xlabel("latency + frame period (ms): warning the camera costs")
    ax2.set_ylabel("contacts")
    ax2.grid(True, lw=0.3)
    ax2.set_ylim(bottom=0)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
