"""What Fig. 7 and Fig. 8 share: locating scenarios, running every method, writing results.json, styles."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from sim.cspace import Run, Scenario
from sim.cspace.sweep import SweepPoint

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "config" / "scenarios"

# The paper draws F_RS solid, MD dot-dashed and PD dashed; the cluster methods get dotted lines.
STYLE: dict[str, dict[str, Any]] = {
    "rs": {"color": "black", "ls": "-", "lw": 2.2, "label": "F_RS"},
    "cog": {"color": "tab:green", "ls": ":", "lw": 1.6, "label": "COG (eq. 3)"},
    "rel": {"color": "tab:purple", "ls": ":", "lw": 1.6, "label": "REL (eq. 4)"},
    "md": {"color": "tab:blue", "ls": "-.", "lw": 1.8, "label": "MD C-Force"},
    "pd": {"color": "tab:red", "ls": "--", "lw": 1.8, "label": "PD C-Force"},
    "none": {"color": "0.5", "ls": "-", "lw": 1.0, "label": "none"},
}


def scenario_path(name: str) -> Path:
    return SCENARIO_DIR / f"{name}.yaml"


def sweep_dict(points: list[SweepPoint]) -> dict[str, Any]:
    return {"method": "rs", "points": [
        {"update_period_s": p.update_period_s, "critical_speed": p.critical_speed,
         "bracket": list(p.bracket), "saturated": p.saturated} for p in points]}


def results_dict(sc: Scenario, runs: dict[str, Run], **extra: Any) -> dict[str, Any]:
    return {"scenario": sc.to_dict(), "methods": {k: r.metrics.to_dict() for k, r in runs.items()}, **extra}


def write_json(path: Path, data: dict[str, Any]) -> None:
    def default(o: Any) -> Any:
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        raise TypeError(f"not JSON serialisable: {type(o)}")

    path.write_text(json.dumps(data, indent=2, default=default) + "\n", encoding="utf-8")


def setup_axes_cspace(ax: Any, sc: Scenario) -> None:
    lx, ly = sc.limits_rad
    ax.set_xlim(-lx, lx)
    ax.set_ylim(-ly, ly)
    ax.set_aspect("equal")
    ax.set_xlabel("q1 (rad)")
    ax.set_ylabel("q2 (rad)")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.plot(*sc.start, "o", color="tab:green", ms=8, zorder=5)
    ax.annotate("Start", sc.start, xytext=(6, -12), textcoords="offset points")
    ax.plot(*sc.target, "*", color="tab:orange", ms=14, zorder=5)
    ax.annotate("Target", sc.target, xytext=(6, 6), textcoords="offset points")


def plot_sweep(points: list[SweepPoint], speed: float, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    dts = [p.update_period_s for p in points]
    crit = [p.critical_speed for p in points]
    ax.plot(dts, crit, "o-", color="black", label="critical speed (F_RS alone)")
    ax.fill_between(dts, 0, crit, color="tab:green", alpha=0.15, label="F_RS avoids")
    ax.axhline(speed, color="tab:red", ls="--", lw=1, label=f"Fig. 8 obstacle speed {speed:.2f} rad/s")
    ax.set_xlabel("perception update period Δt (s)")
    ax.set_ylabel("obstacle speed (rad/s)")
    ax.set_ylim(0, max(max(crit), speed) * 1.2)
    ax.set_title("Fastest obstacle F_RS still avoids, vs Δt")
    ax.grid(True, lw=0.3)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)
