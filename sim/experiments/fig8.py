"""Paper Fig. 8: a fast C-obstacle on a collision course; F_RS alone collides, MD and PD evade it.

``sweep`` adds the critical obstacle speed below which F_RS alone avoids it, per update period Δt.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sim.cspace import Run, Scenario, load_scenario, run_scenario
from sim.cspace.sweep import SweepPoint, sweep_update_period
from sim.experiments.cspace_common import (
    STYLE,
    plot_sweep,
    results_dict,
    scenario_path,
    setup_axes_cspace,
    sweep_dict,
    write_json,
)


def plot_fig8(sc: Scenario, runs: dict[str, Run], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 6))
    gs = fig.add_gridspec(2, 2, width_ratios=[1.15, 1])
    ax = fig.add_subplot(gs[:, 0])
    axc = fig.add_subplot(gs[0, 1])
    axf = fig.add_subplot(gs[1, 1], sharex=axc)
    setup_axes_cspace(ax, sc)
    t_end = max(float(r.t[-1]) for r in runs.values())
    longest = max(runs.values(), key=lambda r: r.t[-1])
    active = [iv for r in runs.values() if (iv := r.force_interval()) is not None]
    t0 = max(0.0, min(float(longest.t[a]) for a, _ in active) - 0.3) if active else 0.0
    t1 = min(t_end, max(float(r.t[b]) for r in runs.values() if (iv := r.force_interval()) for b in iv[1:])
             + 0.2) if active else t_end
    stride = max(1, int(round(0.2 / sc.update_period_s)))
    shown = longest.update_times[(longest.update_times >= t0) & (longest.update_times <= t1)][::stride]
    cmap = plt.get_cmap("viridis")
    norm = plt.Normalize(float(shown[0]), float(shown[-1])) if shown.size > 1 else plt.Normalize(0, 1)

    def draw(a: Any, notes: bool) -> None:
        for tu in shown:
            b = sc.obstacle.boundary(float(tu))
            a.plot(b[:, 0], b[:, 1], ls="--", lw=0.9, color=cmap(norm(tu)))
        for name, r in runs.items():
            st = STYLE.get(name, STYLE["none"])
            a.plot(r.q[:, 0], r.q[:, 1], color=st["color"], ls=st["ls"], lw=st["lw"],
                   label=st["label"] if notes else None)
            # q at the instants the obstacle is drawn, coloured like that obstacle outline
            idx = np.searchsorted(r.t, shown[shown <= float(r.t[-1])])
            a.scatter(r.q[idx, 0], r.q[idx, 1], c=[cmap(norm(float(r.t[i]))) for i in idx], s=22, zorder=4,
                      edgecolors=st["color"], linewidths=0.8)
            if r.collided:
                b = sc.obstacle.boundary(float(r.t[-1]))
                a.plot(b[:, 0], b[:, 1], color="red", lw=1.5)
                a.plot(*r.q[-1], "x", color="red", ms=14, mew=3, zorder=7)
                if notes:
                    # the text goes to the empty lower middle of the plot, away from the inset (upper left)
                    a.annotate(f"{st['label']} collides\n(the true obstacle then: solid red)", r.q[-1],
                               xytext=(0.74, 0.2), textcoords="axes fraction", color="red", fontsize=9,
                               ha="center", arrowprops={"arrowstyle": "->", "color": "red"},
                               bbox={"boxstyle": "round", "fc": "white", "ec": "red", "alpha": 0.85})

    draw(ax, True)
    zoom = ax.inset_axes((0.03, 0.56, 0.42, 0.42))
    draw(zoom, False)
    near = [r.q[iv[0]: iv[1] + 1] for r in runs.values() if (iv := r.force_interval()) is not None]
    near = near or [r.q for r in runs.values()]
    lo, hi = np.min([n.min(axis=0) for n in near], axis=0), np.max([n.max(axis=0) for n in near], axis=0)
    pad = 0.08
    zoom.set_xlim(lo[0] - pad, hi[0] + pad)
    zoom.set_ylim(lo[1] - pad, hi[1] + pad)
    zoom.set_aspect("equal")
    zoom.tick_params(labelsize=7)
    zoom.text(0.03, 0.03, "zoom: evasive manoeuvres", transform=zoom.transAxes, fontsize=8)
    ax.indicate_inset_zoom(zoom, edgecolor="0.4")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=norm)
    fig.colorbar(sm, ax=ax, fraction=0.04, pad=0.02, label="obstacle update time (s); dots: q at that time")
    ax.set_title(f"Fig. 8: moving C-obstacle ({np.linalg.norm(sc.obstacle.velocity):.2f} rad/s, "
                 f"seen every Δt = {sc.update_period_s:.2f} s, dashed)")
    ax.legend(loc="lower right", fontsize=8)
    for name, r in runs.items():
        st = STYLE.get(name, STYLE["none"])
        axc.plot(r.t, r.clearance, color=st["color"], ls=st["ls"], lw=st["lw"] * 0.7, label=st["label"])
        axf.plot(r.t, np.linalg.norm(r.f_r, axis=1), color=st["color"], ls=st["ls"], lw=st["lw"] * 0.7)
    axc.axhline(0.0, color="red", lw=0.8, label="collision (clearance 0)")
    axc.set_ylim(-0.05, 1.0)
    axc.set_ylabel("clearance to true obstacle (rad)")
    axc.grid(True, lw=0.3)
    axc.legend(fontsize=7, ncol=2)
    axf.set_xlabel("t (s)")
    axf.set_ylabel("|F_R| (rad/s²)\nunit-mass point")
    axf.grid(True, lw=0.3)
    axc.set_xlim(0, t_end)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)


def run_fig8(out_dir: Path, scenario: Path | None = None, methods: list[str] | None = None,
             sweep: bool = False) -> dict[str, Any]:
    sc = load_scenario(scenario or scenario_path("fig8"))
    runs = run_scenario(sc, methods)
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_fig8(sc, runs, out_dir / "fig8.png")
    figures = ["fig8.png"]
    extra: dict[str, Any] = {}
    if sweep:
        points: list[SweepPoint] = sweep_update_period(sc)
        extra["sweep"] = sweep_dict(points) | {"meet_time_s": sc.sweep.meet_time_s}
        plot_sweep(points, float(np.linalg.norm(sc.obstacle.velocity)), out_dir / "fig8_sweep.png")
        figures.append("fig8_sweep.png")
    res = results_dict(sc, runs, figures=figures, **extra)
    write_json(out_dir / "results.json", res)
    return res
