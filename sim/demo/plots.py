"""PNG plots of a demo run: joints vs reference, pressures, P_t and stiffness, loop timing."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.config import Config
from controller.service.service import CycleRecorder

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


def write_realtime_plots(out: Path, cfg: Config, sc: Any, states: list[dict[str, Any]], t: NDArray[np.float64],
                         truth: list[dict[str, Any]], forces: dict[str, tuple[Any, Any]],
                         summary: dict[str, Any]) -> list[str]:
    """The real-time hand demo: joints vs reference, distance, F_R, stiffness, contact force, lateness; workspace."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from controller.control.arm_model import ArmModel
    from sim.experiments.hand_scenario import ISO

    def col(key: str) -> NDArray[np.float64]:
        return np.array([[np.nan if x is None else x for x in d[key]] for d in states], dtype=float)

    tt = np.array([d["t"] for d in truth])
    fig, axes = plt.subplots(6, 1, figsize=(10, 14), sharex=True)
    q, qr = col("q"), col("q_ref")
    for j in range(3):
        axes[0].plot(t, qr[:, j], color=COLORS[j], lw=1.0, ls="--")
        axes[0].plot(t, q[:, j], color=COLORS[j], lw=1.6, label=f"q{j + 1}")
    axes[0].set_ylabel("q (rad)\n— meas, -- ref")
    axes[0].legend(fontsize=8, ncol=3, loc="lower left")
    for tr in summary.get("targets", []):
        for ax in axes:
            ax.axvline(tr["t_cmd_s"], color="0.5", lw=0.6)
    est = np.array([np.nan if d.get("min_distance_m") is None else d["min_distance_m"] for d in states])
    axes[1].plot(tt, np.array([d["clearance_m"] for d in truth]) * 100, color="k", lw=1.4,
                 label="true clearance to hand/forearm")
    axes[1].plot(t, np.minimum(est, 1.0) * 100, ".", color="tab:red", ms=2,
                 label="perceived nearest obstacle (table too)")
    sep = np.array([np.nan if d.get("separation_m") is None else d["separation_m"] for d in states])
    if np.isfinite(sep).any():
        axes[1].plot(t, np.minimum(sep, 1.0) * 100, ".", color="tab:blue", ms=2,
                     label="perceived separation to the nearest body (static scene excluded)")
    appr = np.array([np.nan if d.get("approach_mps") is None else d["approach_mps"] for d in states])
    if np.isfinite(appr).any():
        ax_a = axes[1].twinx()
        ax_a.plot(t, appr, color="tab:green", lw=0.8, label="approach speed (m/s, + closing)")
        ax_a.set_ylabel("approach (m/s)")
        ax_a.legend(fontsize=8, loc="upper right")
    axes[1].axhline(0, color="red", lw=0.8)
    axes[1].set_ylim(-1, 45)
    axes[1].set_ylabel("distance (cm)")
    axes[1].legend(fontsize=8)
    fr = np.abs(col("f_r"))
    for j in range(3):
        axes[2].plot(t, fr[:, j], color=COLORS[j], lw=1.2, label=f"|F_R,{j + 1}|")
    axes[2].set_ylabel("|F_R| (Nm)")
    axes[2].legend(fontsize=8, ncol=3)
    sp = col("stiffness_pct")
    for j in range(3):
        axes[3].plot(t, sp[:, j], color=COLORS[j], lw=1.2, label=f"joint {j + 1}")
    axes[3].set_ylim(0, 105)
    axes[3].set_ylabel("stiffness (%)")
    axes[3].legend(fontsize=8, ncol=3)
    drew = False
    for region, (ft, f) in forces.items():
        if np.size(f) and np.max(f) > 1.0:
            axes[4].plot(ft, f, lw=1.2, label=f"{region} (peak {np.max(f):.0f} N)")
            drew = True
    axes[4].axhline(ISO["hand"]["transient_n"], color="red", lw=0.8, ls="--", label="ISO hand transient 280 N")
    axes[4].axhline(ISO["hand"]["quasi_static_n"], color="orange", lw=0.8, ls="--", label="quasi-static 140 N")
    if not drew:
        axes[4].text(0.5, 0.5, "no contact", transform=axes[4].transAxes, ha="center")
    axes[4].set_ylim(0, 320)
    axes[4].set_ylabel("contact force (N)")
    axes[4].legend(fontsize=7, loc="upper right")
    lat = np.array([d.get("lateness_us") or np.nan for d in states], dtype=float)
    axes[5].plot(t, lat, ".", ms=2, color="0.3")
    axes[5].set_ylabel("loop lateness (µs)\n(sampled)")
    axes[5].set_xlabel("scenario time (s): 0 = the hand starts moving")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"Real-time demo ({summary['mode']}): a hand at {sc.speed_mps} m/s, seen only by the camera")
    fig.tight_layout()
    names = [_save(fig, out, "hand_timeline.png")]

    arm = ArmModel.from_config(cfg.robot)
    fig, ax = plt.subplots(figsize=(7, 6))
    cmap = plt.get_cmap("viridis")
    t_end = float(max(t[-1] if t.size else 1.0, tt[-1] if tt.size else 1.0))
    for ts in np.arange(0.0, t_end, 0.5):
        i = int(np.argmin(np.abs(tt - ts)))
        c = cmap(ts / t_end)
        p = arm.joint_positions(np.asarray(truth[i]["q"]))
        ax.plot(p[:, 0], p[:, 1], "-o", color=c, lw=2, ms=3, alpha=0.8)
        for b in truth[i]["bodies"]:
            x, y = b["pos"]
            if b["kind"] == "circle":
                ax.add_patch(Circle((x, y), b["radius"], fill=False, color=c, lw=1))
            else:
                dx, dy = b["half_length"] * np.cos(b["angle"]), b["half_length"] * np.sin(b["angle"])
                ax.plot([x - dx, x + dx], [y - dy, y + dy], color=c, lw=1, alpha=0.6)
    ax.add_patch(plt.Rectangle((-0.8, -0.3), 1.6, 0.2, color="0.85"))
    ax.set_xlim(-0.8, 1.0)
    ax.set_ylim(-0.3, 0.9)
    ax.set_aspect("equal")
    ax.grid(lw=0.3)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, t_end))
    fig.colorbar(sm, ax=ax, fraction=0.04, label="scenario time (s), every 0.5 s")
    ax.set_title("True arm (plant) and hand/forearm, from the plant's truth channel")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    fig.tight_layout()
    names.append(_save(fig, out, "hand_workspace.png"))
    plt.close("all")
    return names
