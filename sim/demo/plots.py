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
    for i, tr in enumerate(summary.get("targets", [])):
        for ax in axes:
            ax.axvline(tr["t_cmd_s"], color="0.5", lw=0.6, alpha=0.6, label="move command sent" if i == 0 else None)
        label = f"T{i + 1}" + (f" {tr['stiffness_policy']}" if tr.get("stiffness_policy", "max") != "max" else "")
        axes[0].annotate(label, xy=(tr["t_cmd_s"], 1.0), xycoords=("data", "axes fraction"), xytext=(3, -12),
                         textcoords="offset points", fontsize=8, color="0.3")
    axes[-1].legend(loc="lower right", ncol=4, fontsize=8)
    axes[0].plot([], [], color="r", alpha=0.15, lw=6, label="beyond the joint limit")
    axes[0].legend(loc="lower left", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Joint angles vs reference (Arimoto PD + gravity compensation); T1-T5: the targets")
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
    else:
        a1.text(0.5, 0.5, "lock-step run on simulated time:\nno wake-up lateness to show", ha="center",
                va="center", transform=a1.transAxes, fontsize=10, color="0.35")
        a1.set_xticks([])
        a1.set_yticks([])
    if compute_us.size:
        hi = max(float(np.percentile(compute_us, 99.9)) * 1.5, 10.0)
        a2.hist(np.clip(compute_us, 0, hi), bins=80, color="#2ca02c", log=True)
        a2.axvline(lp["compute_us"]["p50"], color="k", lw=1, label=f"p50 {lp['compute_us']['p50']} µs")
        a2.axvline(lp["compute_us"]["p99"], color="k", ls="--", lw=1, label=f"p99 {lp['compute_us']['p99']} µs")
        a2.set_xlabel("controller compute per cycle (µs)")
        a2.legend(fontsize=8)
        a2.set_ylabel("cycles")
        a2.set_title("Controller cycle (CAN poll → setpoints + SYNC), wall-clock on this host")
    fig.tight_layout()
    names.append(_save(fig, out, "loop_timing.png"))
    plt.close("all")
    return names


def _save(fig: Any, out: Path, name: str) -> str:
    fig.savefig(out / name, dpi=110)
    return name


def plot_contact_forces(ax: Any, forces: dict[str, tuple[np.ndarray, np.ndarray]]) -> tuple[bool, float]:
    """Each touched body region's true contact force against time (regions that never exceed 1 N are left
    out); returns whether any was drawn and the peak."""
    drew, peak = False, 0.0
    for region, (ft, f) in forces.items():
        if np.size(f) and np.max(f) > 1.0:
            peak = max(peak, float(np.max(f)))
            ax.plot(ft, f, lw=1.2, label=f"{region} (peak {np.max(f):.0f} N)")
            drew = True
    return drew, peak

def write_realtime_plots(out: Path, cfg: Config, sc: Any, states: list[dict[str, Any]], t: NDArray[np.float64],
                         truth: list[dict[str, Any]], forces: dict[str, tuple[Any, Any]],
                         summary: dict[str, Any]) -> list[str]:
    """The real-time hand demo: joints vs reference, distances, approach speed, F_R, stiffness, contact force,
    lateness (``hand_timeline.png``); the arm and the bodies in the workspace (``hand_workspace.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Rectangle

    from controller.control.arm_model import ArmModel
    from sim.experiments.hand_scenario import ISO
    from sim.scene.shapes import Box, room

    def col(key: str) -> NDArray[np.float64]:
        return np.array([[np.nan if x is None else x for x in (d.get(key) or [None] * 3)] for d in states],
                        dtype=float)

    def scalar(key: str) -> NDArray[np.float64]:
        return np.array([np.nan if d.get(key) is None else float(d[key]) for d in states], dtype=float)

    tt = np.array([d["t"] for d in truth])
    fig, axes = plt.subplots(7, 1, figsize=(10, 17), sharex=True,
                             gridspec_kw={"height_ratios": [1.3, 1.3, 0.8, 1, 0.9, 0.9, 1]})
    q, qr = col("q"), col("q_ref")
    for j in range(3):
        axes[0].plot(t, qr[:, j], color=COLORS[j], lw=1.0, ls="--")
        axes[0].plot(t, q[:, j], color=COLORS[j], lw=1.6, label=f"q{j + 1} measured")
    axes[0].plot([], [], color="0.3", lw=1.0, ls="--", label="reference (dashed, per joint)")
    axes[0].set_ylabel("joint angle (rad)")
    targets = summary.get("targets", [])
    for i, tr in enumerate(targets):
        for ax in axes:
            ax.axvline(tr["t_cmd_s"], color="0.45", lw=0.8, ls=":")
        axes[0].annotate(f"T{i + 1} sent", xy=(tr["t_cmd_s"], 1.0), xycoords=("data", "axes fraction"),
                         xytext=(3, -11), textcoords="offset points", fontsize=8, color="0.25")
    if targets:
        axes[0].plot([], [], color="0.45", lw=0.8, ls=":", label="move command sent (dotted, all panels)")
    axes[0].legend(fontsize=7, ncol=3, loc="lower left")

    clear = np.array([d["clearance_m"] for d in truth]) * 100
    est, sep = scalar("min_distance_m") * 100, scalar("separation_m") * 100
    dyn = scalar("dynamic_distance_m") * 100
    axes[1].plot(tt, clear, color="k", lw=1.6, label="true clearance arm – hand/forearm (simulation)")
    if np.isfinite(sep).any():
        axes[1].plot(t, sep, ".", color="tab:blue", ms=3, label="perceived separation to the nearest tracked body")
    elif np.isfinite(dyn).any():
        axes[1].plot(t, dyn, ".", color="tab:blue", ms=3, label="perceived nearest moving obstacle")
    axes[1].plot(t, est, ".", color="tab:red", ms=1.5, alpha=0.5,
                 label="perceived nearest obstacle point of any kind (the table is ~8 cm below)")
    finite = np.concatenate([x[np.isfinite(x)] for x in (clear, sep, est, dyn)])
    top = float(min(max(finite.max() if finite.size else 50.0, 10.0), 150.0)) * 1.08
    axes[1].set_ylim(0, top)
    axes[1].set_ylabel("distance (cm)")
    axes[1].legend(fontsize=7, loc="center right")

    appr = scalar("approach_mps")
    if np.isfinite(appr).any():
        axes[2].plot(t, appr, color="tab:green", lw=1.0, label="approach speed of the nearest body")
        axes[2].axhline(0, color="0.5", lw=0.6)
        axes[2].legend(fontsize=7, loc="upper right")
    else:
        axes[2].text(0.5, 0.5, "no body tracking in this run's telemetry", transform=axes[2].transAxes,
                     ha="center", va="center", fontsize=8, color="0.4")
    axes[2].set_ylabel("approach (m/s)\n> 0 closing")

    fr = np.abs(col("f_r"))
    for j in range(3):
        axes[3].plot(t, fr[:, j], color=COLORS[j], lw=1.2, label=f"joint {j + 1}")
    axes[3].set_ylabel("|F_R| (Nm)")
    axes[3].legend(fontsize=7, ncol=3, loc="upper right", title="repulsive C-Force", title_fontsize=7)
    sp = col("stiffness_pct")
    for j in range(3):
        axes[4].plot(t, sp[:, j], color=COLORS[j], lw=1.2, label=f"joint {j + 1}")
    axes[4].set_ylim(0, 105)
    axes[4].set_ylabel("stiffness\n(% of MAX)")
    axes[4].legend(fontsize=7, ncol=3, loc="lower right")

    drew, peak = plot_contact_forces(axes[5], forces)
    axes[5].axhline(ISO["hand"]["transient_n"], color="red", lw=0.8, ls="--", label="ISO/TS 15066 hand, transient")
    axes[5].axhline(ISO["hand"]["quasi_static_n"], color="orange", lw=0.8, ls="--", label="hand, quasi-static")
    if not drew:
        axes[5].text(0.5, 0.45, "no contact", transform=axes[5].transAxes, ha="center", fontsize=9)
    axes[5].set_ylim(0, max(320.0, peak * 1.1))
    axes[5].set_ylabel("contact force (N)")
    axes[5].legend(fontsize=7, loc="upper right", ncol=3)

    lat = scalar("lateness_us") / 1e3
    axes[6].plot(t, np.maximum(lat, 1e-3), ".", ms=2, color="0.3", label="lateness of every 10th cycle (telemetry)")
    lp = (summary.get("loop") or {}).get("lateness_us") or {}
    for key, style, name in (("p99", "--", "p99"), ("max", "-", "maximum")):
        if lp.get(key) is not None:
            v = float(lp[key]) / 1e3
            axes[6].axhline(max(v, 1e-3), color="tab:red", lw=0.9, ls=style,
                            label=f"all cycles' {name}: {_ms_label(v)} (loop statistics)")
    axes[6].set_yscale("log")
    hi = max([float(np.nanmax(lat)) if np.isfinite(lat).any() else 1.0] + [float(v) / 1e3 for v in
             (lp.get("max"), lp.get("p99")) if v is not None])
    axes[6].set_ylim(5e-4, max(hi, 1.0) * 300)  # room above the data for the legend
    axes[6].set_ylabel("loop wake-up\nlateness (ms)")
    axes[6].legend(fontsize=7, loc="upper right")
    axes[6].set_xlabel("scenario time (s): 0 = the hand starts moving")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"Real-time demo ({summary['mode']}): a hand at {sc.speed_mps} m/s, seen only by the camera")
    fig.tight_layout(rect=(0, 0, 1, 0.985))
    names = [_save(fig, out, "hand_timeline.png")]
    if (summary.get("contact_detection") or {}).get("enabled"):
        names.append(_contact_plot(out, cfg, t, col("residual_nm"), [str(d.get("reaction") or "") for d in states],
                                   forces, summary, col("contact_threshold_nm")))

    arm = ArmModel.from_config(cfg.robot)
    fig, ax = plt.subplots(figsize=(8, 6))
    cmap = plt.get_cmap("viridis")
    t_end = float(max(t[-1] if t.size else 1.0, tt[-1] if tt.size else 1.0))
    pts: list[NDArray[np.float64]] = []
    last_bodies: list[tuple[float, float]] = []
    for ts in np.arange(0.0, t_end + 1e-9, 1.0):
        i = int(np.argmin(np.abs(tt - ts)))
        c = cmap(ts / t_end)
        p = arm.joint_positions(np.asarray(truth[i]["q"]))
        pts.append(p)
        ax.plot(p[:, 0], p[:, 1], "-o", color=c, lw=2.5, ms=3, alpha=0.75)
        where = [tuple(np.round(b["pos"], 2)) for b in truth[i]["bodies"]]
        if where == last_bodies:
            continue  # the hand has not moved since the last snapshot: drawn once
        last_bodies = where
        for b in truth[i]["bodies"]:
            x, y = b["pos"]
            pts.append(np.array([[x - b["radius"], y - b["radius"]], [x + b["radius"], y + b["radius"]]]))
            if b["kind"] == "circle":
                ax.add_patch(Circle((x, y), b["radius"], fill=False, color=c, lw=1.3))
            else:
                dx, dy = b["half_length"] * np.cos(b["angle"]), b["half_length"] * np.sin(b["angle"])
                ax.plot([x - dx, x + dx], [y - dy, y + dy], color=c, lw=5, alpha=0.35, solid_capstyle="round")
                pts.append(np.array([[x - dx, y - dy], [x + dx, y + dy]]))
    allp = np.vstack(pts) if pts else np.zeros((1, 2))
    x0, x1 = float(allp[:, 0].min()) - 0.1, float(allp[:, 0].max()) + 0.1
    y0, y1 = min(float(allp[:, 1].min()), -0.1) - 0.08, float(allp[:, 1].max()) + 0.1
    for name, shape in zip(("table", "wall"), room(), strict=False):
        if name == "table" and isinstance(shape, Box):  # the wall stands behind the arm plane: not drawn
            blo, bhi = shape.lo, shape.hi
            ax.add_patch(Rectangle((max(blo[0], x0 - 1), max(blo[1], y0 - 1)),
                                   min(bhi[0], x1 + 1) - max(blo[0], x0 - 1),
                                   min(bhi[1], y1 + 1) - max(blo[1], y0 - 1), color="0.85", zorder=0))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    fig.set_size_inches(9.0, min(9.0, max(3.5, 7.6 * (y1 - y0) / (x1 - x0) + 1.3)))  # no empty bands
    ax.grid(lw=0.3)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, t_end))
    fig.colorbar(sm, ax=ax, fraction=0.04, shrink=0.75, label="scenario time (s): a snapshot every 1 s")
    ax.legend(handles=[Line2D([], [], color="0.3", lw=2.5, marker="o", ms=3, label="arm (true q): base, joints, tip"),
                       Line2D([], [], color="0.3", lw=0, marker="o", ms=9, mfc="none", label="hand (drawn when moved)"),
                       Line2D([], [], color="0.3", lw=5, alpha=0.35, label="forearm"),
                       Rectangle((0, 0), 1, 1, color="0.85", label="table (static scene)")],
              fontsize=8, loc="lower right")
    ax.set_title("The true arm (plant) and the hand/forearm, from the plant's truth channel")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m), up")
    fig.tight_layout()
    names.append(_save(fig, out, "hand_workspace.png"))
    plt.close("all")
    return names


REACTION_COLORS = {"retract": "tab:purple", "hold": "tab:orange", "float": "tab:cyan"}


def _contact_plot(out: Path, cfg: Config, t: NDArray[np.float64], residual: NDArray[np.float64], reaction: list[str],
                  forces: dict[str, tuple[Any, Any]], summary: dict[str, Any],
                  threshold: NDArray[np.float64] | None = None) -> str:
    """``contact_timeline.png``: the observer's residual per joint against its threshold, the reaction stage
    running (shaded), the detections and resumes, and the true contact force with the ISO/TS 15066 limits.
    ``threshold``: per sample the thresholds the detector used (telemetry ``contact_threshold_nm``, dynamic:
    the configured ones plus the inertial term); where missing (older telemetry) the configured ones."""
    import matplotlib.pyplot as plt

    from sim.experiments.hand_scenario import ISO

    c = summary.get("contact_detection") or {}
    base = np.asarray(cfg.safety.contact_threshold_nm, dtype=float)
    thr = np.broadcast_to(base, residual.shape).copy()
    if threshold is not None and threshold.shape == residual.shape:
        ok = np.isfinite(threshold) & (threshold > 0)
        thr[ok] = threshold[ok]
    dynamic = bool(np.any(thr > base * (1 + 1e-6)))
    fig, axes = plt.subplots(3, 1, figsize=(10, 8.5), sharex=True, gridspec_kw={"height_ratios": [1.4, 0.5, 1.1]})
    for j in range(3):
        axes[0].plot(t, np.abs(residual[:, j]) / thr[:, j], color=COLORS[j], lw=1.1,
                     label=f"joint {j + 1} (threshold {base[j]:g} Nm{' + inertial' if dynamic else ''})")
    axes[0].axhline(1.0, color="red", lw=0.9, ls="--", label="threshold" + (" (dynamic)" if dynamic else ""))
    axes[0].axhline(cfg.safety.contact_release_ratio, color="0.4", lw=0.8, ls=":", label="release level")
    rel = np.abs(residual) / thr
    top = float(np.nanmax(rel)) if np.isfinite(rel).any() else 1.0
    axes[0].set_ylim(0, min(max(1.3, top * 1.05), 4.0))
    axes[0].set_ylabel("|residual| / threshold\n(every 10th cycle)")
    res = c.get("residual") or {}
    if res.get("max_nm"):
        axes[0].set_title("loop-rate max |r| " + " / ".join(f"{x:.2f}" for x in res["max_nm"]) + " Nm, p99 "
                          + " / ".join(f"{x:.2f}" for x in res.get("p99_nm") or []) + " Nm", fontsize=8)
    names = ["retract", "hold", "float"]
    for k, name in enumerate(names):
        on = np.array([r == name for r in reaction])
        axes[1].fill_between(t, k, k + 0.8, where=on, color=REACTION_COLORS[name], step="mid", alpha=0.8)
    axes[1].set_yticks([k + 0.4 for k in range(len(names))], names)
    axes[1].set_ylim(-0.1, len(names))
    axes[1].set_ylabel("reaction")
    drew, peak = plot_contact_forces(axes[2], forces)
    region = (summary.get("hand") or {}).get("region", "hand")
    lim = ISO.get(region, ISO["hand"])
    axes[2].axhline(lim["transient_n"], color="red", lw=0.8, ls="--", label=f"ISO/TS 15066 {region}, transient")
    axes[2].axhline(lim["quasi_static_n"], color="orange", lw=0.8, ls="--", label="quasi-static")
    if not drew:
        axes[2].text(0.5, 0.45, "no contact", transform=axes[2].transAxes, ha="center", fontsize=9)
    axes[2].set_ylim(0, max(1.1 * lim["transient_n"], peak * 1.1))
    axes[2].set_ylabel("true contact force (N)")
    for e in c.get("events") or []:
        if e.get("t") is None:
            continue
        det = "link" in e
        for ax in axes:
            ax.axvline(e["t"], color="red" if det else "green", lw=0.9, ls="-" if det else "--")
    axes[2].plot([], [], color="red", lw=0.9, label="contact detected")
    axes[2].plot([], [], color="green", lw=0.9, ls="--", label="task resumed")
    axes[0].legend(fontsize=7, ncol=3, loc="upper right")
    axes[2].legend(fontsize=7, ncol=2, loc="upper right")
    axes[2].set_xlabel("scenario time (s): 0 = the hand starts moving")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"Contact detection and reaction ({summary.get('scene', 'avoid')} scene): "
                 f"{c.get('detections', 0)} detection(s), {c.get('false_detections', 0)} without a touch")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    name = _save(fig, out, "contact_timeline.png")
    plt.close(fig)
    return name


def _ms_label(ms: float) -> str:
    """A duration for a legend: ms to two decimals, or µs below 0.1 ms (a 3 µs p99 is not "0.00 ms")."""
    return f"{ms:.2f} ms" if ms >= 0.1 else f"{ms * 1e3:.1f} µs"
