"""PNG plots of a demo run: joints vs reference, pressures, P_t and stiffness, loop timing."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.config import Config
from controller.service import CycleRecorder

COLORS = ("#1f77b4", "#d62728", "#2ca02c")


def write_plots(out: Path, rec: CycleRecorder, lateness_us: NDArray[np.float64], compute_us: NDArray[np.float64],
                summary: dict[str, Any], cfg: Config) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = rec.series("t")
    names: list[str] = []
    running = rec.state[: rec.n] == 3  # State.RUNNING's code

    # 1. joint angles vs reference
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    q, qr, qt = rec.series("q"), rec.series("q_ref"), rec.series("q_target")
    lim = cfg.robot.joint_limit_rad
    for j, ax in enumerate(axes):
        ax.plot(t, qt[:, j], color="0.6", lw=1.0, ls=":", label="target")
        ax.plot(t, qr[:, j], color="k", lw=1.0, ls="--", label="reference")
        ax.plot(t, q[:, j], color=COLORS[j], lw=1.6, label="measured")
        ax.axhspan(lim[j], lim[j] + 0.2, color="r", alpha=0.08)
        ax.axhspan(-lim[j] - 0.2, -lim[j], color="r", alpha=0.08)
        ax.set_ylim(-lim[j] - 0.1, lim[j] + 0.1)
        ax.set_ylabel(f"q{j + 1} (rad)")
        ax.grid(alpha=0.3)
    axes[-1].legend(loc="lower right", ncol=3, fontsize=8)
    for i, tr in enumerate(summary.get("targets", [])):
        for ax in axes:
            ax.axvline(tr["t_cmd_s"], color="0.5", lw=0.6, alpha=0.6)
        label = f"T{i + 1}" + (f" {tr['stiffness_policy']}" if tr.get("stiffness_policy", "max") != "max" else "")
        axes[0].annotate(label, xy=(tr["t_cmd_s"], 1.0), xycoords=("data", "axes fraction"), xytext=(3, -12),
                         textcoords="offset points", fontsize=8, color="0.3")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Joint angles vs reference (Arimoto PD + gravity compensation)")
    fig.tight_layout()
    names.append(_save(fig, out, "joints.png"))

    # 2. pressures commanded and measured
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    pa, pb = rec.series("p_cmd_ag"), rec.series("p_cmd_ant")
    ma, mb = rec.series("p_meas_ag"), rec.series("p_meas_ant")
    for j, ax in enumerate(axes):
        ax.plot(t, pa[:, j], color="#1f77b4", lw=1.0, ls="--", label="agonist cmd")
        ax.plot(t, ma[:, j], color="#1f77b4", lw=1.4, label="agonist meas")
        ax.plot(t, pb[:, j], color="#ff7f0e", lw=1.0, ls="--", label="antagonist cmd")
        ax.plot(t, mb[:, j], color="#ff7f0e", lw=1.4, label="antagonist meas")
        ax.set_ylim(-0.1, cfg.pressure.p_max_bar + 0.2)
        ax.set_ylabel(f"joint {j + 1} (bar)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", ncol=4, fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Muscle pressures: setpoints (dashed) and sensors (valve lag 50 ms + 10 ms dead time)")
    fig.tight_layout()
    names.append(_save(fig, out, "pressures.png"))

    # 3. total pressure P_t and stiffness %
    fig, ax = plt.subplots(figsize=(10, 4))
    pt = rec.series("pt")
    for j in range(3):
        ax.plot(t, pt[:, j], color=COLORS[j], lw=1.4, label=f"P_t joint {j + 1}")
    ax.set_ylim(0, cfg.pressure.pt_max_bar * 1.15)
    ax.set_ylabel("P_t (bar)")
    ax.set_xlabel("time (s)")
    ptmax = cfg.pressure.pt_max_bar

    def to_pct(x: Any) -> Any:
        return np.asarray(x) * (100.0 / ptmax)

    def to_bar(x: Any) -> Any:
        return np.asarray(x) * (ptmax / 100.0)

    sec = ax.secondary_yaxis("right", functions=(to_pct, to_bar))
    sec.set_ylabel("stiffness (% of MAX)")
    if np.any(~running):
        ax.fill_between(t, 0, cfg.pressure.pt_max_bar * 1.15, where=~running, color="0.85", alpha=0.6,
                        label="not running (safe pressures)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Total muscle pressure P_t: MAX, then V-VST (soft while moving) for the last target")
    fig.tight_layout()
    names.append(_save(fig, out, "stiffness.png"))

    # 4. loop lateness and compute histograms
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    lp = summary["loop"]
    if lateness_us.size:
        hi = max(float(np.percentile(lateness_us, 99.9)) * 1.5, 10.0)
        a1.hist(np.clip(lateness_us, 0, hi), bins=80, color="#1f77b4", log=True)
        for key, style in (("p50", "-"), ("p99", "--"), ("p999", ":")):
            a1.axvline(lp["lateness_us"][key], color="k", ls=style, lw=1, label=f"{key} {lp['lateness_us'][key]} µs")
        a1.set_xlabel(f"wake-up lateness (µs, clipped at {hi:.0f}; max {lp['lateness_us']['max']:.0f})")
        a1.set_ylabel("cycles")
        a1.legend(fontsize=8)
        a1.set_title(f"Loop lateness at {lp['rate_hz']:g} Hz ({lp['overruns']} overruns)")
    if compute_us.size:
        hi = max(float(np.percentile(compute_us, 99.9)) * 1.5, 10.0)
        a2.hist(np.clip(compute_us, 0, hi), bins=80, color="#2ca02c", log=True)
        a2.axvline(lp["compute_us"]["p50"], color="k", lw=1, label=f"p50 {lp['compute_us']['p50']} µs")
        a2.axvline(lp["compute_us"]["p99"], color="k", ls="--", lw=1, label=f"p99 {lp['compute_us']['p99']} µs")
        a2.set_xlabel("controller compute per cycle (µs)")
        a2.legend(fontsize=8)
        a2.set_title("Controller cycle (CAN poll → setpoints + SYNC)")
    fig.tight_layout()
    names.append(_save(fig, out, "loop_timing.png"))
    plt.close("all")
    return names


def _save(fig: Any, out: Path, name: str) -> str:
    fig.savefig(out / name, dpi=110)
    return name
