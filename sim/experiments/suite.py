"""Randomised hand-approach scenario suite: per C-Force method x stiffness policy, how often is there contact,
how hard, within ISO/TS 15066 or not, and how long does the task take.

Each seed draws one approach (``draw_scenario``): body region (hand with forearm / forearm broadside), speed
0.2-2.0 m/s, the point it heads for (on the arm's path between the task's two configurations), the direction
it comes from, when it starts and how long it stays. Every method x policy runs the *same* approaches, so
the comparison is paired. Deterministic for a seed (plant, camera noise and scenario all derive from it);
runs go to ``workers`` spawn processes, results are ordered by seed regardless of completion order.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from controller.config import Config, load_config
from controller.control.arm_model import ArmModel
from sim.experiments.arm_common import write_json
from sim.experiments.hand_scenario import POLICIES, HandScenario, run_hand
from sim.runners.vision_lockstep import build_index, experiment_config

SPEED_RANGE = (0.2, 2.0)
_INDEX: Any = None


def draw_scenario(seed: int, arm: ArmModel, base: HandScenario | None = None) -> HandScenario:
    """One approach from ``seed``: where on the arm's path, from which direction, how fast, when, which body."""
    base = base or HandScenario(t_move_s=0.4, duration_s=5.0)
    rng = np.random.default_rng(seed)
    qa, qb = np.asarray(base.q_a), np.asarray(base.q_b)
    s = rng.uniform(0.25, 0.75)
    q = qa + s * (qb - qa)
    p = arm.joint_positions(q)
    link = int(rng.integers(1, 3))  # links 2 and 3: the ones a hand meets in the workspace
    u = rng.uniform(0.3, 0.9)
    aim = p[link] + u * (p[link + 1] - p[link])
    ang = rng.uniform(-math.pi, math.pi)
    d = np.array([math.cos(ang), math.sin(ang)])
    start = aim - d * 0.55
    if start[1] < 0.02:  # keep it out of the table: come from above instead
        d[1] = -abs(d[1])
        start = aim - d * 0.55
    speed = float(rng.uniform(*SPEED_RANGE))
    region = "hand" if rng.random() < 0.7 else "forearm"
    return HandScenario(q_a=base.q_a, q_b=base.q_b, t_move_s=base.t_move_s, hand_from=(float(start[0]),
                        float(start[1])), hand_to=(float(aim[0]), float(aim[1])), speed_mps=speed,
                        t_enter_s=float(rng.uniform(0.0, 1.6)), dwell_s=float(rng.uniform(0.5, 1.5)), region=region,
                        duration_s=base.duration_s, seed=seed)


def _init(cfg: Config) -> None:
    global _INDEX
    _INDEX = build_index(cfg)


def _one(job: tuple[Config, HandScenario, str, str]) -> dict[str, Any]:
    cfg, sc, method, policy = job
    r = run_hand(cfg, sc, method, policy, _INDEX, keep_trace=False)
    m = {k: v for k, v in r.metrics.items() if k != "iso"}
    m["iso"] = r.metrics["iso"]
    return {"seed": sc.seed, "method": method, "policy": policy, **m}


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    keys = sorted({(r["method"], r["policy"]) for r in rows})
    for method, policy in keys:
        rs = [r for r in rows if r["method"] == method and r["policy"] == policy]
        hit = [r for r in rs if r["contact"]]
        ttt = [r["time_to_target_s"] for r in rs if r["time_to_target_s"] is not None]
        out[f"{method}/{policy}"] = {
            "runs": len(rs),
            "share_no_contact": sum(not r["contact"] for r in rs) / len(rs),
            "contacts": len(hit),
            "peak_force_n_mean_in_contact": float(np.mean([r["peak_force_n"] for r in hit])) if hit else None,
            "peak_force_n_max": max((r["peak_force_n"] for r in hit), default=0.0),
            "impulse_ns_mean_in_contact": float(np.mean([r["impulse_ns"] for r in hit])) if hit else None,
            "share_within_iso": sum(r["within_iso"] for r in rs) / len(rs),
            "share_reached": len(ttt) / len(rs),
            "time_to_target_s_median": float(np.median(ttt)) if ttt else None,
        }
    return out


def run_suite(out_dir: Path, seeds: int, cfg: Config | None = None, *, first_seed: int = 0,
              methods: list[str] | None = None, policies: list[str] | None = None, grid: int = 24,
              workers: int = 2, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    cfg = experiment_config(cfg or load_config(), grid=grid)
    methods = methods or ["md", "pd"]
    policies = policies or list(POLICIES)
    arm = ArmModel.from_config(cfg.robot)
    scenarios = [draw_scenario(s, arm) for s in range(first_seed, first_seed + seeds)]
    jobs = [(cfg, sc, m, p) for sc in scenarios for m in methods for p in policies]
    t0 = time.perf_counter()
    build_index(cfg)  # once, before the workers load it from the cache
    rows: list[dict[str, Any]] = []
    if workers <= 1:
        _init(cfg)
        for i, job in enumerate(jobs):
            rows.append(_one(job))
            if progress and (i + 1) % max(1, len(policies)) == 0:
                progress(f"{i + 1}/{len(jobs)} runs, {time.perf_counter() - t0:.0f} s")
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_init, initargs=(cfg,)) as pool:
            for i, row in enumerate(pool.imap_unordered(_one, jobs, chunksize=1)):
                rows.append(row)
                if progress and ((i + 1) % 10 == 0 or i + 1 == len(jobs)):
                    progress(f"{i + 1}/{len(jobs)} runs, {time.perf_counter() - t0:.0f} s")
    rows.sort(key=lambda r: (r["seed"], r["method"], r["policy"]))
    doc = {"experiment": "suite", "seeds": [first_seed, first_seed + seeds], "grid": grid, "methods": methods,
           "policies": policies, "camera": {"rate_hz": cfg.camera.rate_hz, "latency_ms": cfg.camera.latency_ms},
           "summary": summarise(rows), "scenarios": [asdict(s) for s in scenarios], "runs": rows,
           "wall_s": round(time.perf_counter() - t0, 1), "workers": workers}
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_suite(doc, out_dir / "suite.png")
    doc["figures"] = ["suite.png"]
    write_json(out_dir / "results.json", doc)
    (out_dir / "summary.md").write_text(summary_markdown(doc), encoding="utf-8")
    return doc


def plot_suite(doc: dict[str, Any], out: Path) -> None:
    """Per method/policy: shares (no contact, within ISO, reached) and, per run, peak force vs hand speed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summ = doc["summary"]
    names = list(summ)
    speeds = {s["seed"]: s["speed_mps"] for s in doc["scenarios"]}
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 4.8), width_ratios=[1, 1.3])
    x = np.arange(len(names))
    w = 0.27
    for k, (key, label, c) in enumerate([("share_no_contact", "no contact", "tab:green"),
                                         ("share_within_iso", "within ISO/TS 15066", "tab:blue"),
                                         ("share_reached", "target reached", "0.5")]):
        ax.bar(x + (k - 1) * w, [100 * summ[n][key] for n in names], w, label=label, color=c)
    ax.set_xticks(x, names, rotation=20, fontsize=8)
    ax.set_ylabel("% of runs")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(True, axis="y", lw=0.3)
    ax.set_title(f"{len(speeds)} seeded hand approaches")
    cmap = plt.get_cmap("tab10")
    for i, n in enumerate(names):
        method, policy = n.split("/")
        rs = [r for r in doc["runs"] if r["method"] == method and r["policy"] == policy and r["contact"]]
        ax2.scatter([speeds[r["seed"]] for r in rs], [r["peak_force_n"] for r in rs], s=14, color=cmap(i),
                    label=f"{n} ({len(rs)} contacts)", alpha=0.7)
    ax2.axhline(280, color="red", lw=0.8, ls="--")
    ax2.text(0.01, 285, "hand transient limit 280 N", color="red", fontsize=7, transform=ax2.get_yaxis_transform())
    ax2.set_xlim(*SPEED_RANGE)
    ax2.set_xlabel("hand speed (m/s)")
    ax2.set_ylabel("peak contact force (N), runs with contact")
    ax2.grid(True, lw=0.3)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def summary_markdown(doc: dict[str, Any]) -> str:
    def f(v: Any, nd: int = 1) -> str:
        return "-" if v is None else f"{v:.{nd}f}"

    lines = [f"# Hand-approach suite: seeds {doc['seeds'][0]}..{doc['seeds'][1] - 1}, grid {doc['grid']}^3, "
             f"camera {doc['camera']['rate_hz']} Hz / {doc['camera']['latency_ms']} ms\n",
             "| method/policy | no contact | contacts | peak N (mean / max) | impulse N s (mean) | within ISO "
             "| reached | time to target s (median) |", "|---|---|---|---|---|---|---|---|"]
    for k, s in doc["summary"].items():
        lines.append(f"| {k} | {100 * s['share_no_contact']:.0f} % | {s['contacts']} | "
                     f"{f(s['peak_force_n_mean_in_contact'])} / {f(s['peak_force_n_max'])} | "
                     f"{f(s['impulse_ns_mean_in_contact'], 2)} | {100 * s['share_within_iso']:.0f} % | "
                     f"{100 * s['share_reached']:.0f} % | {f(s['time_to_target_s_median'], 2)} |")
    return "\n".join(lines) + "\n"
