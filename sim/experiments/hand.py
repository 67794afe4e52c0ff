"""Paper Fig. 12 and beyond: a simulated human hand enters the workspace during a point-to-point task.

Two cases, each run under the MAX, CF-VST (100-30 %) and combined stiffness policies with the C-Force on
(``--method``, default MD), the hand seen only through the simulated depth camera:

- ``slow``: the hand (with its forearm behind it) walks into the arm's path at 0.5 m/s and waits there
  while the arm starts its move; the C-Force must hold the arm off it (the paper: a quasi-static human is
  safe), then the hand leaves and the arm completes the task.
- ``fast``: the hand at 2 m/s strikes link 2 of the arm waiting at its start from 40 cm away and presses
  6 cm in for 1 s: it covers the camera's period + latency (~93 ms) in ~19 cm, and the valves need another
  60 ms to soften, so contact cannot be avoided; the report compares the contact force and the ISO/TS
  15066 check per policy. (A hand crossing the path of the *moving* arm at 2 m/s is a coin toss on timing
  — whether it hits at all changes with a few ms — which is what the scenario suite samples.)
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from controller.config import Config, load_config
from controller.control.arm_model import ArmModel
from sim.experiments.arm_common import write_json
from sim.experiments.hand_scenario import ISO, POLICIES, HandRun, HandScenario, run_hand, scenario_dict
from sim.runners.vision_lockstep import build_index, experiment_config


def strike_scenario(q_a: tuple[float, float, float] = (0.6, 0.2, 0.1), speed_mps: float = 2.0,
                    start_m: float = 0.40, press_m: float = 0.06) -> HandScenario:
    """A hand that strikes link 2 of the arm waiting at ``q_a`` from ``start_m`` away (perpendicular, from the
    side gravity does not lean the arm onto) and presses ``press_m`` into it for 1 s; the move starts later."""
    p = ArmModel.from_config(load_config().robot).joint_positions(np.asarray(q_a))
    mid = 0.5 * (p[1] + p[2])
    th = q_a[0] + q_a[1]
    n = np.array([np.cos(th), np.sin(th)])  # perpendicular to link 2, on its upper side
    touch = 0.045 + 0.02
    return HandScenario(q_a=q_a, hand_from=tuple(mid + n * start_m), hand_to=tuple(mid + n * (touch - press_m)),
                        speed_mps=speed_mps, t_enter_s=0.5, dwell_s=1.0, t_move_s=2.5, duration_s=5.0, exit_m=0.5)


CASES: dict[str, HandScenario] = {
    "slow": HandScenario(speed_mps=0.5, t_enter_s=0.0, t_move_s=1.3, dwell_s=2.0, duration_s=6.0),
    "fast": strike_scenario(),
}
COLORS = {"MAX": "black", "CF-VST": "tab:red", "combined": "tab:purple"}


def run_hand_experiment(out_dir: Path, cfg: Config | None = None, *, method: str = "md", grid: int = 32,
                        cases: list[str] | None = None, policies: list[str] | None = None, plots: bool = True,
                        progress: Callable[[str], None] | None = None, camera_kill_before_s: float | None = None,
                        suite_seeds: list[int] | None = None) -> dict[str, Any]:
    """Fig. 12's cases per policy; with ``camera_kill_before_s`` each also with the camera killed that long
    before its closest approach (``sim.experiments.camera_kill``), and ``suite_seeds`` adds the suite's
    scenarios of those seeds as cases (``seed<N>``)."""
    cfg = experiment_config(cfg or load_config(), grid=grid)
    t_wall = time.perf_counter()
    index = build_index(cfg)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc: dict[str, Any] = {"experiment": "hand", "method": method, "grid": grid,
                           "camera": {"rate_hz": cfg.camera.rate_hz, "latency_ms": cfg.camera.latency_ms,
                                      "noise_m": cfg.camera.noise_m,
                                      "invalid_fraction": cfg.camera.invalid_fraction},
                           "iso_ts_15066": ISO, "cases": {}, "figures": []}
    todo: dict[str, HandScenario] = {c: CASES[c] for c in (cases if cases is not None else
                                                         ([] if suite_seeds else list(CASES)))}
    if suite_seeds:
        from sim.experiments.suite import draw_scenario

        arm = ArmModel.from_config(cfg.robot)
        todo.update({f"seed{s}": draw_scenario(s, arm) for s in suite_seeds})
    for case, sc in todo.items():
        runs: dict[str, HandRun] = {}
        if camera_kill_before_s is not None:
            from sim.experiments.camera_kill import pair_metrics, plot_pairs, run_pair

            pairs = {pol: run_pair(cfg, sc, method, pol, index, camera_kill_before_s)
                     for pol in policies or list(POLICIES)}
            doc.setdefault("camera_kill", {"before_s": camera_kill_before_s, "cases": {}})
            doc["camera_kill"]["cases"][case] = {"scenario": scenario_dict(sc),
                                                 "policies": {p: pair_metrics(*ab) for p, ab in pairs.items()}}
            for pol, (w, k) in pairs.items():
                if not progress:
                    continue
                wm, km = w.metrics, k.metrics
                progress(f"{case} {pol}: camera working peak {wm['peak_force_n']:.1f} N clearance "
                         f"{wm['min_clearance_m'] * 100:.1f} cm | killed at {k.scenario.camera_kill_s:.2f} s "
                         f"peak {km['peak_force_n']:.1f} N clearance {km['min_clearance_m'] * 100:.1f} cm, "
                         f"fallback {km['fallback_modes']} hold {km['hold_reasons']}")
            if plots:
                name = f"camera_kill_{case}.png"
                plot_pairs(f"{case}: {sc.region} {sc.speed_mps:.2f} m/s, camera killed {camera_kill_before_s} s "
                           f"before closest approach ({method})", pairs, out_dir / name)
                doc["figures"].append(name)
            continue
        for pol in policies or list(POLICIES):
            runs[pol] = run_hand(cfg, sc, method, pol, index)
            m = runs[pol].metrics
            if progress:
                progress(f"{case:4s} {pol:8s} contact={m['contact']!s:5s} "
                         f"min clearance {m['min_clearance_m'] * 100:6.1f} cm  peak {m['peak_force_n']:6.1f} N  "
                         f"impulse {m['impulse_ns']:5.2f} N s  "
                         f"ISO ok={m['within_iso']}  time to target {m['time_to_target_s']}")
        doc["cases"][case] = {"scenario": scenario_dict(sc), "policies": {k: r.metrics for k, r in runs.items()}}
        if plots:
            name = f"fig12_{case}.png"
            plot_hand(cfg, case, runs, out_dir / name)
            doc["figures"].append(name)
    doc["wall_s"] = round(time.perf_counter() - t_wall, 2)
    write_json(out_dir / "results.json", doc)
    return doc


def plot_hand(cfg: Config, case: str, runs: dict[str, HandRun], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    arm = ArmModel.from_config(cfg.robot)
    fig = plt.figure(figsize=(13, 10))
    gs = fig.add_gridspec(4, 2, width_ratios=[1.0, 1.25])
    axw = fig.add_subplot(gs[:, 0])
    axd = fig.add_subplot(gs[0, 1])
    axf = fig.add_subplot(gs[1, 1], sharex=axd)
    axs = fig.add_subplot(gs[2, 1], sharex=axd)
    axc = fig.add_subplot(gs[3, 1], sharex=axd)
    ref = runs.get("CF-VST") or next(iter(runs.values()))
    sc = ref.scenario
    # workspace: the CF-VST arm every 0.25 s, coloured by time, and the hand's lead point at those times
    cmap = plt.get_cmap("viridis")
    times = np.arange(0.0, sc.duration_s + 1e-9, 0.25)
    for tt in times:
        i = min(int(np.searchsorted(ref.t, tt)), len(ref.t) - 1)
        p = arm.joint_positions(ref.q[i])
        c = cmap(tt / sc.duration_s)
        axw.plot(p[:, 0], p[:, 1], "-o", color=c, lw=2, ms=3, alpha=0.8)
        hp, _v = sc.mount(tt)
        axw.add_patch(Circle((float(hp[0]), float(hp[1])), 0.045, fill=False, color=c, lw=1))
    axw.plot(*np.array([sc.hand_from, sc.hand_to]).T, "--", color="tab:orange", lw=1, label="hand path")
    axw.add_patch(plt.Rectangle((-0.8, -0.3), 1.6, 0.2, color="0.85"))
    axw.text(-0.75, -0.2, "table", fontsize=8)
    axw.set_xlim(-0.8, 0.85)
    axw.set_ylim(-0.3, 0.9)
    axw.set_aspect("equal")
    axw.grid(True, lw=0.3)
    axw.set_xlabel("x (m)")
    axw.set_ylabel("y (m)")
    axw.legend(fontsize=8, loc="upper left")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, sc.duration_s))
    fig.colorbar(sm, ax=axw, fraction=0.04, pad=0.02, label="t (s): arm (CF-VST run) and hand every 0.25 s")
    axw.set_title(f"{case} hand, {sc.speed_mps:.1f} m/s ({ref.method} C-Force)")
    for pol, r in runs.items():
        c = COLORS.get(pol, "0.4")
        axd.plot(r.t, np.minimum(r.clearance_m, 1.0) * 100, color=c, lw=1.3, label=f"{pol}: true")
        est = np.array([(t, d) for t, d in r.estimated_distance if d is not None])
        if est.size and pol == "CF-VST":
            axd.plot(est[:, 0], np.minimum(est[:, 1], 1.0) * 100, ".", color=c, ms=3,
                     label="camera: nearest seen obstacle (table too)")
        axf.plot(r.t, np.abs(r.f_r[:, 0]), color=c, lw=1.2, label=f"{pol} |F_R,1|")
        axs.plot(r.t, r.pt_pct[:, 0], color=c, lw=1.0, label=pol)
        for region, (tf, f) in r.force_n.items():
            if f.size and f.max() > 1.0:
                axc.plot(tf, f, color=c, lw=1.2, ls="-" if region == "hand" else "--",
                         label=f"{pol} {region} (peak {f.max():.0f} N)")
    axd.axhline(0, color="red", lw=0.8)
    axd.set_ylabel("min distance (cm)")
    axd.set_ylim(-1, 40)
    axd.legend(fontsize=7, ncol=2)
    axd.grid(True, lw=0.3)
    axf.set_ylabel("|F_R,1| (Nm)")
    axf.legend(fontsize=7)
    axs.set_ylabel("stiffness j1 (%)")
    axs.set_ylim(0, 105)
    axs.grid(True, lw=0.3)
    axs.legend(fontsize=7)
    axf.grid(True, lw=0.3)
    axc.axhline(ISO["hand"]["transient_n"], color="red", lw=0.8, ls="--")
    axc.text(0.02, ISO["hand"]["transient_n"] + 5, "ISO/TS 15066 hand transient 280 N", fontsize=7, color="red")
    axc.axhline(ISO["hand"]["quasi_static_n"], color="orange", lw=0.8, ls="--")
    axc.text(0.02, ISO["hand"]["quasi_static_n"] + 5, "quasi-static 140 N", fontsize=7, color="orange")
    axc.set_ylabel("contact force (N)")
    axc.set_xlabel("t (s)")
    axc.grid(True, lw=0.3)
    if axc.get_legend_handles_labels()[0]:
        axc.legend(fontsize=7)
    else:
        axc.text(0.5, 0.5, "no contact", transform=axc.transAxes, ha="center")
    axc.set_ylim(0, max(320.0, axc.get_ylim()[1]))
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
