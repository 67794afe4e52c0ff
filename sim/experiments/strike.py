"""The fast strike against its physical bound: how low can the peak force of a hand striking the waiting arm be?

The hand (ISO hand: 0.6 kg on 75 N/mm + 50 N s/m, driven by a mount at v) strikes the middle of link 2 of
the arm waiting at rest (``sim.experiments.hand.strike_scenario``). Three figures per speed:

- ``analytic_limp_n``: the two-mass model — the hand mass hits the link's effective mass m_R (ArmModel,
  along the link's normal) inelastically, then the mount, still at v, compresses the hand's spring against
  both: peak of k y + c y' for M = m_H + m_R starting at y' = v m_R / M;
- ``sim_bound_n``: the same strike in the plant with no controller at all — the arm held still by the test
  rig until 3 ms before the impact, then free — at the total pressure the valves can have reached by the
  impact if they start venting the moment the camera's first frame of the hand arrives (P_t,max
  exp(-(warning - dead time) / lag)): the muscles' passive stiffness and damping add to m_R and cannot be
  vented faster. With a warning shorter than the dead time this is the arm at full stiffness;
- the controlled runs (MAX / CF-VST, paper avoidance alone and with contact detection + reaction).

The warning is the camera's: the impact time (measured in the CF-VST run) minus the arrival of the first
frame that can show the hand moving — the hand starts at ``t_enter_s``, the next capture is at most one frame
period later and arrives ``camera.latency_ms`` after it (worst phase). Until session 5 it was the first cycle
with F_R != 0; since the perception margins grew (issue 12) the hand resting 40 cm away already gives a tiny
tapered F_R from the start, so that measure said 530-650 ms. What the controller actually used is reported
beside it: the first cycle with |F_R| > 0.5 Nm (``f_r_warning_s``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from controller.config import Config, load_config
from controller.control.arm_model import ArmModel
from sim.experiments.arm_common import write_json
from sim.experiments.hand import strike_scenario
from sim.experiments.hand_scenario import ISO, _bodies, run_hand
from sim.plant.arm import SoftArmPlant
from sim.runners.vision_lockstep import build_index, experiment_config

SPEEDS = (1.2, 2.0)
HAND_DAMPING_NSPM = 50.0  # the hand obstacle's damper (hand_scenario._bodies)
F_R_ACTING_NM = 0.5  # |F_R| above this: the C-Force reacts to the strike (a tapered cell at the edge gives less)


def camera_first_motion_s(cfg: Config, t_start_s: float) -> float:
    """Latest arrival of the first frame that can show a body that starts moving at ``t_start_s``: the next
    capture within one frame period, delivered ``camera.latency_ms`` after it."""
    return t_start_s + 1.0 / cfg.camera.rate_hz + cfg.camera.latency_ms * 1e-3


def analytic_limp_peak(v: float, m_hand: float, m_robot: float, k: float, c: float, dt: float = 1e-6) -> float:
    """Peak mount force of the two-mass strike (see the module docstring), integrated in small steps."""
    m = m_hand + m_robot
    u, y, best, t = m_hand * v / m, 0.0, 0.0, 0.0
    while t < 0.1:
        f = k * y + c * (v - u)
        if f < 0.0:
            break
        best = max(best, f)
        u += f / m * dt
        y += (v - u) * dt
        t += dt
    return best


def simulated_bound(cfg: Config, v: float, pt_bar: float, dt: float = 5e-4) -> float:
    """Peak force of the strike on the uncontrolled plant at total pressure ``pt_bar`` (split evenly)."""
    sc = strike_scenario(speed_mps=v)
    plant = SoftArmPlant(cfg, q0=sc.q_a, p0_bar=(pt_bar / 2.0, pt_bar / 2.0))
    parts = _bodies(plant, sc)
    t_hit = sc.t_enter_s + (0.40 - 0.065) / v  # strike_scenario: starts 0.40 m out, touches at 0.065 m
    plant.hold_joints(list(sc.q_a))
    released, t = False, 0.0
    while t < t_hit + 0.2:
        if not released and t >= t_hit - 0.003:
            plant.hold_joints([None, None, None])
            released = True
        p, vel = sc.mount(t)
        for part in parts:
            c = p + part.offset
            part.obstacle.move_to((float(c[0]), float(c[1])), (float(vel[0]), float(vel[1])), part.angle)
        plant.step(dt)
        t += dt
    return max(float(part.obstacle.history.arrays()[1].max()) for part in parts)


def run_strike(out_dir: Path, cfg: Config | None = None, *, grid: int = 24, speeds: tuple[float, ...] = SPEEDS,
               progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    cfg = experiment_config(cfg or load_config(), grid=grid)
    t_wall = time.perf_counter()
    index = build_index(cfg)
    arm = ArmModel.from_config(cfg.robot)
    hand = ISO["hand"]
    rows: dict[str, Any] = {}
    for v in speeds:
        sc = strike_scenario(speed_mps=v)
        m_r = arm.effective_mass(np.asarray(sc.q_a), 1, 0.5)
        row: dict[str, Any] = {"effective_mass_kg": m_r,
                               "analytic_limp_n": analytic_limp_peak(v, hand["mass_kg"], m_r, hand["stiffness_npm"],
                                                                     HAND_DAMPING_NSPM),
                               "iso_annex_a_n": v * math.sqrt(hand["stiffness_npm"] * hand["mass_kg"] * m_r
                                                              / (hand["mass_kg"] + m_r)),
                               "runs": {}}
        warn = f_r_warn = None
        for policy in ("MAX", "CF-VST"):
            for safety in ("paper", "detect"):
                r = run_hand(cfg, sc, "md", policy, index, safety=safety)
                m = r.metrics
                t_imp = m["first_touch_s"]
                acting = np.flatnonzero(np.linalg.norm(r.f_r, axis=1) > F_R_ACTING_NM)
                if policy == "CF-VST" and safety == "paper" and t_imp is not None:
                    warn = t_imp - camera_first_motion_s(cfg, sc.t_enter_s)
                    if acting.size:
                        f_r_warn = t_imp - float(r.t[acting[0]])
                row["runs"][f"{policy}+{safety}"] = {
                    "peak_force_n": m["peak_force_n"], "impulse_ns": m["impulse_ns"],
                    "quasi_static_peak_n": max((x["quasi_static_peak_n"] for x in m["iso"].values()), default=0.0),
                    "detection_delay_ms": None if m["detection_delay_s"] is None else 1e3 * m["detection_delay_s"],
                    "reached": m["time_to_target_s"] is not None}
                if progress:
                    progress(f"{v} m/s {policy}+{safety}: peak {m['peak_force_n']:.1f} N")
        p = cfg.plant
        vent = 0.0 if warn is None else max(0.0, warn - p.valve_dead_time_s)
        pt_impact = cfg.pressure.pt_max_bar * math.exp(-vent / p.valve_lag_s) if p.valve_lag_s > 0 else 0.0
        row.update({"warning_s": warn, "f_r_warning_s": f_r_warn, "pt_at_impact_bar": pt_impact,
                    "sim_bound_n": simulated_bound(cfg, v, pt_impact),
                    "sim_limp_n": simulated_bound(cfg, v, 0.0),
                    "sim_full_stiffness_n": simulated_bound(cfg, v, cfg.pressure.pt_max_bar)})
        best = min(x["peak_force_n"] for x in row["runs"].values())
        row["best_over_bound"] = best / row["sim_bound_n"] - 1.0
        rows[f"{v:g}"] = row
    doc = {"experiment": "strike", "grid": grid, "speeds": rows, "wall_s": round(time.perf_counter() - t_wall, 1)}
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "results.json", doc)
    (out_dir / "strike.md").write_text(strike_markdown(doc), encoding="utf-8")
    plot_strike(doc, out_dir / "strike.png")
    doc["figures"] = ["strike.png"]
    write_json(out_dir / "results.json", doc)
    return doc


def plot_strike(doc: dict[str, Any], out: Path) -> None:
    """Per speed: the bounds (limp arm, at the reachable pressure, at full pressure) beside the runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [("sim_limp_n", "limp arm at rest"), ("sim_bound_n", "bound (valves vented from first frame)"),
             ("sim_full_stiffness_n", "arm at full P_t, no control")]
    runs = ["MAX+paper", "CF-VST+paper", "CF-VST+detect"]
    speeds = list(doc["speeds"])
    fig, ax = plt.subplots(figsize=(8, 4.2))
    w = 0.8 / (len(names) + len(runs))
    for i, v in enumerate(speeds):
        r = doc["speeds"][v]
        vals = [r[k] for k, _ in names] + [r["runs"][k]["peak_force_n"] for k in runs]
        for k, y in enumerate(vals):
            ax.bar(i + (k - (len(vals) - 1) / 2) * w, y, w, color=f"C{k}",
                   label=(names + [(n, n) for n in runs])[k][1] if i == 0 else None)
    ax.axhline(ISO["hand"]["transient_n"], color="red", ls="--", lw=0.8)
    ax.text(0.01, ISO["hand"]["transient_n"] + 5, "hand transient limit", color="red", fontsize=7,
            transform=ax.get_yaxis_transform())
    ax.set_xticks(range(len(speeds)), [f"{v} m/s" for v in speeds])
    ax.set_ylabel("peak contact force (N)")
    ax.set_title("fast strike on link 2: measured peaks against the physical bound")
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(True, axis="y", lw=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def strike_markdown(doc: dict[str, Any]) -> str:
    lines = ["| v (m/s) | m_R (kg) | camera warning (ms) | F_R warning (ms) | P_t at impact (bar) | analytic limp N | "
             "sim limp N | sim bound N | sim full stiffness N | MAX N | CF-VST N | CF-VST + detect N | best / bound |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for v, r in doc["speeds"].items():
        runs = r["runs"]
        warn = "-" if r["warning_s"] is None else f"{1e3 * r['warning_s']:.0f}"
        frw = "-" if r.get("f_r_warning_s") is None else f"{1e3 * r['f_r_warning_s']:.0f}"
        lines.append(f"| {v} | {r['effective_mass_kg']:.2f} | {warn} | {frw} | {r['pt_at_impact_bar']:.2f} | "
                     f"{r['analytic_limp_n']:.0f} | {r['sim_limp_n']:.0f} | {r['sim_bound_n']:.0f} | "
                     f"{r['sim_full_stiffness_n']:.0f} | {runs['MAX+paper']['peak_force_n']:.1f} | "
                     f"{runs['CF-VST+paper']['peak_force_n']:.1f} | {runs['CF-VST+detect']['peak_force_n']:.1f} | "
                     f"{100 * r['best_over_bound']:+.1f} % |")
    return "\n".join(lines) + "\n"
