"""The camera dies mid-run (issue 20): each hand scenario twice, the camera working and killed a given time
before the working run's closest approach, plotted side by side.

Used by ``softarm experiment hand --camera-kill-before S`` (the Fig. 12 cases, or suite seeds with
``--suite-seeds``); the suite's paired statistics are ``softarm experiment suite --camera-kill-before S``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.config import Config
from sim.experiments.hand_scenario import ISO, HandRun, HandScenario, run_hand

COLORS = {"MAX": "black", "CF-VST": "tab:red", "combined": "tab:purple"}
MODE_COLORS = {"hold": "tab:orange", "away": "tab:green", "released": "tab:blue"}


def run_pair(cfg: Config, sc: HandScenario, method: str, policy: str, index: Any,
             kill_before_s: float) -> tuple[HandRun, HandRun]:
    """(camera working, camera killed ``kill_before_s`` before the working run's closest approach)."""
    work = run_hand(cfg, sc, method, policy, index)
    t_kill = max(0.0, float(work.metrics["t_min_clearance_s"]) - kill_before_s)
    return work, run_hand(cfg, replace(sc, camera_kill_s=t_kill), method, policy, index)


def pair_metrics(work: HandRun, killed: HandRun) -> dict[str, Any]:
    keep = ("contact", "min_clearance_m", "peak_force_n", "impulse_ns", "within_iso", "time_to_target_s",
            "min_stiffness_pct", "held_s", "fallback_modes", "hold_reasons", "camera_kill_s", "t_min_clearance_s")
    return {"working": {k: work.metrics[k] for k in keep}, "killed": {k: killed.metrics[k] for k in keep},
            "fallback_timeline": [(round(t, 4), m, h) for t, m, h in killed.fallback]}


def plot_pairs(title: str, pairs: dict[str, tuple[HandRun, HandRun]], out: Path) -> None:
    """Clearance, |F_R|, stiffness and contact force over time: camera working (solid) beside killed (dashed),
    the kill time and the killed run's fallback modes shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(10, 10.5), sharex=True)
    axd, axf, axs, axc = axes
    kill_labels: list[tuple[float, str, str]] = []
    # the distance axis spans what the runs reached (capped at 1 m, as plotted), not a fixed 40 cm
    top = max((float(np.max(np.minimum(r.clearance_m, 1.0))) for w_k in pairs.values() for r in w_k
               if r.clearance_m.size), default=0.4) * 100 * 1.08
    for pol, (w, k) in pairs.items():
        c = COLORS.get(pol, "0.4")
        for r, ls, lab in ((w, "-", "camera working"), (k, "--", "camera killed")):
            axd.plot(r.t, np.minimum(r.clearance_m, 1.0) * 100, color=c, ls=ls, lw=1.2, label=f"{pol}, {lab}")
            axf.plot(r.t, np.linalg.norm(r.f_r, axis=1), color=c, ls=ls, lw=1.0)
            axs.plot(r.t, r.pt_pct[:, 0], color=c, ls=ls, lw=1.0)
            tot = None
            for _region, (tf, f) in r.force_n.items():
                tot = f if tot is None else tot + np.interp(tf, tf, f)
                if f.size:
                    axc.plot(tf, f, color=c, ls=ls, lw=1.1, label=f"{pol}, {lab} (peak {f.max():.0f} N)"
                             if f.max() > 1.0 else None)
        t_kill = k.scenario.camera_kill_s
        if t_kill is not None:
            for ax in axes:
                ax.axvline(t_kill, color=c, lw=0.8, ls=":")
            kill_labels.append((t_kill, pol, c))
        # the killed run's fallback modes as bands on the clearance axis
        marks = k.fallback + [(float(k.t[-1]), "", "")]
        for (t0, m, _h), (t1, _m, _h2) in zip(marks[:-1], marks[1:], strict=True):
            if m and t_kill is not None and t0 >= t_kill:
                axd.axvspan(t0, t1, color=MODE_COLORS.get(m, "0.8"), alpha=0.12, lw=0)
    for m, col in MODE_COLORS.items():
        axd.plot([], [], color=col, alpha=0.4, lw=6, label=f"fallback: {m}")
    for t_kill, pol, c in kill_labels:
        axd.text(t_kill, 0.97 * top, f" camera killed ({pol})", fontsize=7, color=c, va="top")
    axd.axhline(0, color="red", lw=0.8, label="contact (0 cm)")
    axd.set_ylim(-2, top)
    axd.set_ylabel("min distance (cm)")
    axd.legend(fontsize=7, ncol=4, loc="lower left", bbox_to_anchor=(0.0, 1.01), frameon=False)  # above, not on
    axf.set_ylabel("|F_R| (Nm)")
    axf.set_ylim(bottom=0)
    axs.set_ylabel("stiffness j1 (%)")
    axs.set_ylim(0, 105)
    # the transient limit of every body region a run touched (the hand's when none did)
    touched = sorted({reg for w_k in pairs.values() for r in w_k for reg, (_t, f) in r.force_n.items()
                      if f.size and f.max() > 1.0}) or ["hand"]
    for reg in touched:
        lim = ISO[reg]["transient_n"]
        axc.axhline(lim, color="red", lw=0.8, ls="--")
        axc.text(0.005, lim, f"ISO/TS 15066 {reg}, transient limit {lim:.0f} N", color="red", fontsize=7,
                 va="bottom", transform=axc.get_yaxis_transform())
    lim = max(ISO[reg]["transient_n"] for reg in touched)
    peak = max((float(f.max()) for w_k in pairs.values() for r in w_k for _t, f in r.force_n.values() if f.size),
               default=0.0)
    axc.set_ylim(0, max(1.15 * lim, 1.1 * peak))
    axc.set_ylabel("contact force (N)")
    axc.set_xlabel("t (s)")
    if axc.get_legend_handles_labels()[0]:
        axc.legend(fontsize=7)
    else:
        axc.text(0.5, 0.5, "no contact", transform=axc.transAxes, ha="center")
    for ax in axes:
        ax.grid(True, lw=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
