"""Paper Fig. 7: a static ellipse C-obstacle; every C-Force method on the same point-to-point task.

Shows that no force acts while the obstacle is beyond the radius (Start to A, a straight segment), that a
safe distance is kept near it (A to B) and that the target is then reached in a straight line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from controller.perception.cobstacle import grid_axes
from sim.cspace import Run, Scenario, load_scenario, run_scenario
from sim.experiments.cspace_common import STYLE, results_dict, scenario_path, setup_axes_cspace, write_json


def straightness(run: Run, upto: int, target: tuple[float, float]) -> float:
    """Largest distance of q[0:upto] from the start-target line (0 for a straight segment)."""
    if upto <= 1:
        return 0.0
    p0 = run.q[0]
    d = np.asarray(target, dtype=float) - p0
    n = np.array([-d[1], d[0]]) / max(float(np.linalg.norm(d)), 1e-12)
    return float(np.max(np.abs((run.q[:upto] - p0) @ n)))


def force_points(runs: dict[str, Run], target: tuple[float, float]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, r in runs.items():
        iv = r.force_interval()
        if iv is None:
            out[name] = None
            continue
        a, b = iv
        out[name] = {"A_time_s": float(r.t[a]), "B_time_s": float(r.t[b]), "A": r.q[a].tolist(),
                     "B": r.q[b].tolist(), "deviation_before_A": straightness(r, a, target)}
    return out


def plot_fig7(sc: Scenario, runs: dict[str, Run], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, (ax, axf) = plt.subplots(1, 2, figsize=(13, 5.6), gridspec_kw={"width_ratios": [1.15, 1]})
    setup_axes_cspace(ax, sc)
    axes = grid_axes(list(sc.limits_rad), sc.grid)
    snap = sc.obstacle.rasterise((axes[0], axes[1]), 0.0, 0)
    lx, ly = sc.limits_rad
    ax.imshow(snap.occupied.T, origin="lower", extent=(-lx, lx, -ly, ly), cmap="Greys", vmin=0, vmax=2.5,
              interpolation="nearest")
    b = sc.obstacle.boundary(0.0)
    ax.plot(b[:, 0], b[:, 1], "k--", lw=1.2, label="C-obstacle (as perceived)")
    for name, r in runs.items():
        st = STYLE.get(name, STYLE["none"])
        ax.plot(r.q[:, 0], r.q[:, 1], color=st["color"], ls=st["ls"], lw=st["lw"], label=st["label"])
    ref = runs.get("rs") or next(iter(runs.values()))
    iv = ref.force_interval()
    if iv is not None:
        for lab, i, off in (("A", iv[0], (-16, 8)), ("B", iv[1], (6, -16))):
            ax.plot(*ref.q[i], "o", color="white", mec="black", ms=7, zorder=6)
            ax.annotate(lab, ref.q[i], xytext=off, textcoords="offset points", fontsize=13, weight="bold")
        ax.add_patch(Circle(tuple(ref.q[iv[0]]), sc.cforce.radius_rad, fill=False, ls=":", color="0.4"))
        ax.annotate("C-Force radius", ref.q[iv[0]] + np.array([-0.2, sc.cforce.radius_rad + 0.03]),
                    fontsize=8, color="0.3")
    ax.set_title("Fig. 7: static C-obstacle (trajectories of every method)")
    ax.legend(loc="upper left", fontsize=8)
    for name, r in runs.items():
        st = STYLE.get(name, STYLE["none"])
        axf.plot(r.t, np.linalg.norm(r.f_r, axis=1), color=st["color"], ls=st["ls"], lw=st["lw"] * 0.7,
                 label=st["label"])
    if iv is not None:
        for lab, i in (("A", iv[0]), ("B", iv[1])):
            axf.axvline(ref.t[i], color="0.4", ls=":")
            axf.text(ref.t[i], axf.get_ylim()[1] * 0.95, f" {lab}", fontsize=12, weight="bold")
    axf.set_xlabel("t (s)")
    axf.set_ylabel("|F_R| (rad/s² on the unit-mass point)")
    axf.set_title("C-Force magnitude: zero before A and after B")
    axf.grid(True, lw=0.3)
    axf.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)


def run_fig7(out_dir: Path, scenario: Path | None = None, methods: list[str] | None = None) -> dict[str, Any]:
    sc = load_scenario(scenario or scenario_path("fig7"))
    runs = run_scenario(sc, methods)
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_fig7(sc, runs, out_dir / "fig7.png")
    res = results_dict(sc, runs, force_points=force_points(runs, sc.target), figures=["fig7.png"])
    write_json(out_dir / "results.json", res)
    return res
