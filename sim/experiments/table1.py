"""Paper Table I and Fig. 9-10: the VST strategies in a free joint step and in the same step into a clamped,
spring-mounted force sensor, in lock-step with the muscle plant, the CAN boards and the controller service.

The task (one for every strategy, nothing tuned per strategy): joint 1 steps from ``q_start`` to
``q_target`` (the reference generator is opened up so the move is a step, as in the paper's step responses);
in the contact run the force plate's face stands across the path, at the place the straight arm reaches at
``contact_q``, ``contact_radius_m`` from the base. The arm moves *up* against gravity, in the muscles' strong
direction, so it is the actuators, not gravity, that drive it into the sensor and clamp it there.

CF-VST learns of the plate only through the simulated depth camera (``sim.runners.vision_lockstep``): the plate is in
view, perception maps it (eq. 2) and the configured C-Force (``cforce.method``) is computed every cycle;
as in the paper's VST tests "the obstacle avoidance module is not executed": the C-Force drives the
stiffness only (``StiffnessOnlyCForce``), its torque is not added.

Metrics: overshoot % (free run, moving joint, past the target over the step size); mean error (free run,
mean |q_1 - q_1,ref| from the step command to the end of the task: the paper's "mean configuration error
compared to the reference"); peak force and impulse ∫F dt over 3 s from the impact time (contact run; impact
= first plate force above ``impact_threshold_n``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.cforce.factory import make_cforce
from controller.config import Config, load_config
from controller.safety.stiffness import StiffnessPolicy
from sim.experiments.arm_common import FRStiffness, StiffnessOnlyCForce, policy_for, step_config, write_json
from sim.experiments.paper import paper_config
from sim.plant.arm import SoftArmPlant
from sim.plant.contact import ForcePlateSpec
from sim.plant.perturb import Perturbation, perturbed_camera, perturbed_config
from sim.runners.lockstep import LockstepRunner
from sim.runners.vision_lockstep import SimVision, build_index, experiment_config, plant_scene
from sim.scene.shapes import room

FloatArray = NDArray[np.float64]

#: the paper's Table I
PAPER: dict[str, dict[str, float]] = {
    "MAX": {"overshoot_pct": 1.48, "mean_error_rad": 0.11, "peak_force_n": 175.67, "impulse_3s_ns": 20.54},
    "MIN": {"overshoot_pct": 19.17, "mean_error_rad": 0.19, "peak_force_n": 124.08, "impulse_3s_ns": 12.19},
    "V-VST": {"overshoot_pct": 7.47, "mean_error_rad": 0.11, "peak_force_n": 143.17, "impulse_3s_ns": 20.78},
    "CF-VSTa": {"overshoot_pct": 1.48, "mean_error_rad": 0.11, "peak_force_n": 146.95, "impulse_3s_ns": 10.61},
    "CF-VSTb": {"overshoot_pct": 1.48, "mean_error_rad": 0.11, "peak_force_n": 104.92, "impulse_3s_ns": 0.99},
}
#: strategy -> (stiffness policy, min %, max %) of P_t,max
STRATEGIES: dict[str, tuple[str, float, float]] = {
    "MAX": ("max", 68.0, 100.0),
    "MIN": ("min", 68.0, 100.0),
    "V-VST": ("v_vst", 68.0, 100.0),
    "CF-VSTa": ("cf_vst", 68.0, 100.0),
    "CF-VSTb": ("cf_vst", 30.0, 100.0),
}
METRICS = ("overshoot_pct", "mean_error_rad", "peak_force_n", "impulse_3s_ns")
COLORS = {"MAX": "black", "MIN": "tab:orange", "V-VST": "tab:green", "CF-VSTa": "tab:blue", "CF-VSTb": "tab:red"}


@dataclass(frozen=True)
class Table1Task:
    q_start: float = -0.95
    q_target: float = -0.2
    contact_q: float = -0.75
    contact_radius_m: float = 0.45
    plate_width_m: float = 0.20
    settle_s: float = 0.6
    """Hold at q_start before the step (the C-obstacle is seen, the stiffness settles)."""
    free_s: float = 3.0
    """Free run after the step command."""
    impulse_window_s: float = 3.0
    contact_extra_s: float = 0.8
    """Contact run: time after the step command allowed for the impact, before the 3 s window."""
    impact_threshold_n: float = 1.0
    grid: int = 32
    seed: int = 1

    def plate(self) -> ForcePlateSpec:
        """Face across the path at contact_q, its outward normal against the motion (CCW for q rising)."""
        a = self.contact_q
        pos = (-self.contact_radius_m * math.sin(a), self.contact_radius_m * math.cos(a))
        sgn = 1.0 if self.q_target > self.q_start else -1.0
        # direction of motion of a point of the straight arm is sgn * (-cos a, -sin a): the face looks back
        normal = a if sgn > 0 else a + math.pi
        return ForcePlateSpec(position_m=pos, normal_angle_rad=normal, width_m=self.plate_width_m)


@dataclass
class Trace:
    t: FloatArray
    q: FloatArray
    q_ref: FloatArray
    pt_pct: FloatArray
    f_r: FloatArray
    force_t: FloatArray = field(default_factory=lambda: np.zeros(0))
    force_n: FloatArray = field(default_factory=lambda: np.zeros(0))
    t_step: float = 0.0
    t_impact: float | None = None
    frames: int = 0
    contacts: list[dict[str, Any]] = field(default_factory=list)  # the safety layer's contact events


def _run(cfg: Config, task: Table1Task, strategy: str, contact: bool, index: Any,
         perturb: Perturbation | None = None) -> Trace:
    """One run; ``perturb``: the plant (and the simulated camera's latency) differ from the controller's
    nominal model, as on a real robot."""
    pol_name, lo, hi = STRATEGIES[strategy]
    period = 1.0 / cfg.loop.rate_hz
    q0 = np.array([task.q_start, 0.0, 0.0])
    p = perturb or Perturbation()
    plant = SoftArmPlant(perturbed_config(cfg, p), seed=task.seed, q0=q0, force_plate=task.plate() if contact else None)
    policy: StiffnessPolicy = policy_for(cfg, pol_name, lo, hi, period)
    adapter = StiffnessOnlyCForce(make_cforce(cfg.cforce))
    vision: SimVision | None = None
    kw: dict[str, Any] = {}
    if pol_name in ("cf_vst", "combined"):
        kw = {"cforce": adapter, "stiffness": FRStiffness(policy, adapter)}
    else:
        kw = {"stiffness": policy}
    runner = LockstepRunner(cfg, plant=plant, **kw)
    if "cforce" in kw:
        vision = SimVision(perturbed_camera(cfg, p), plant_scene(plant, room()), lambda: plant.q,
                           lambda: runner.service.estimator.q, seed=task.seed, index=index)
        runner.service.perception = vision
        runner.hooks.append(vision.hook)
    fr_log: list[FloatArray] = []
    runner.hooks.append(lambda _t: fr_log.append(adapter.last[:1].copy()))
    try:
        runner.start()
        runner.service.move_to(q0)
        runner.run(task.settle_s)
        t_step = runner.t + runner.period
        runner.service.move_to(np.array([task.q_target, 0.0, 0.0]))
        runner.run(task.contact_extra_s + task.impulse_window_s if contact else task.free_s)
        rec = runner.recorder
        t = rec.series("t")
        n = len(t)
        fr = np.concatenate([np.zeros(max(0, n - len(fr_log))), np.ravel(fr_log)[-n:]]) if fr_log else np.zeros(n)
        tr = Trace(t, rec.series("q")[:, 0].copy(), rec.series("q_ref")[:, 0].copy(),
                   rec.series("pt")[:, 0] * (100.0 / cfg.pressure.pt_max_bar), fr, t_step=t_step,
                   frames=vision.processed if vision else 0,
                   contacts=[e for e in runner.service.safety.events if "link" in e])
        if contact and plant.contact_history is not None:
            h = plant.contact_history
            tr.force_t, tr.force_n = h.arrays()
            tr.t_impact = h.first_time_above(task.impact_threshold_n, t_step)
        return tr
    finally:
        runner.close()


def free_metrics(tr: Trace, task: Table1Task) -> dict[str, float]:
    sel = tr.t >= tr.t_step
    step = task.q_target - task.q_start
    past = np.max((tr.q[sel] - task.q_target) * np.sign(step))
    return {"overshoot_pct": 100.0 * max(0.0, float(past)) / abs(step),
            "mean_error_rad": float(np.mean(np.abs(tr.q[sel] - tr.q_ref[sel])))}


def contact_metrics(tr: Trace, task: Table1Task) -> dict[str, float | None]:
    if tr.t_impact is None:
        return {"peak_force_n": 0.0, "impulse_3s_ns": 0.0, "impact_time_s": None, "clamp_force_n": 0.0}
    t0, w = tr.t_impact, task.impulse_window_s
    sel = (tr.force_t >= t0) & (tr.force_t <= t0 + w)
    ft, fn = tr.force_t[sel], tr.force_n[sel]
    imp = float(np.sum(0.5 * (fn[1:] + fn[:-1]) * np.diff(ft))) if ft.size > 1 else 0.0
    late = fn[ft >= t0 + w - 0.5]
    return {"peak_force_n": float(fn.max()) if fn.size else 0.0, "impulse_3s_ns": imp,
            "impact_time_s": t0 - tr.t_step, "clamp_force_n": float(late.mean()) if late.size else 0.0}


def run_table1(out_dir: Path, cfg: Config | None = None, task: Table1Task | None = None,
               strategies: list[str] | None = None, plots: bool = True,
               progress: Callable[[str], None] | None = None, detector: bool = False,
               perturb: Perturbation | None = None) -> dict[str, Any]:
    """The paper's Table I; ``detector``: the contact observer and its reaction on (otherwise the paper's
    set-up: no safety layer beyond the stiffness policy); ``perturb``: the simulated plant and camera differ
    from the controller's nominal model (``sim.plant.perturb``)."""
    task = task or Table1Task()
    # the paper's configuration (sim/experiments/paper.py), not the shipped safe defaults
    cfg = step_config(experiment_config(paper_config(cfg or load_config()), grid=task.grid))
    cfg = replace(cfg, safety=replace(cfg.safety, contact_detection=detector, ssm=False, pfl=False,
                                      preemptive_stiffness=False))
    # the contact runs press the arm into the clamped plate for 3 s on purpose: a blocked joint, which the
    # service's motion check (controller/safety/plausibility.py) would rightly stop after 0.2 s
    cfg = replace(cfg, control=replace(cfg.control, motion_check_s=0.0))
    names = strategies or list(STRATEGIES)
    t_wall = time.perf_counter()
    index = build_index(cfg)
    free: dict[str, Trace] = {}
    hit: dict[str, Trace] = {}
    res: dict[str, dict[str, Any]] = {}
    for name in names:
        free[name] = _run(cfg, task, name, False, index, perturb)
        hit[name] = _run(cfg, task, name, True, index, perturb)
        m: dict[str, Any] = {**free_metrics(free[name], task), **contact_metrics(hit[name], task)}
        sel = (hit[name].t >= hit[name].t_step) & (hit[name].t <= hit[name].t_step + 0.2)
        m["stiffness_pct_at_step"] = float(np.mean(hit[name].pt_pct[sel])) if sel.any() else math.nan
        m["min_stiffness_pct_contact_run"] = float(np.min(hit[name].pt_pct))
        m["camera_frames"] = hit[name].frames
        m["detections_free_run"] = len(free[name].contacts)
        d = hit[name].contacts
        m["detection_delay_contact_s"] = (d[0]["t"] - hit[name].t_impact) if d and hit[name].t_impact else None
        res[name] = m
        if progress:
            progress(f"{name:8s} overshoot {m['overshoot_pct']:6.2f} %  mean error {m['mean_error_rad']:.3f} rad  "
                     f"peak {m['peak_force_n']:7.1f} N  impulse {m['impulse_3s_ns']:7.2f} N s")
    out_dir.mkdir(parents=True, exist_ok=True)
    figures: list[str] = []
    if plots:
        plot_fig9(free, task, out_dir / "fig9_step.png")
        plot_fig10(hit, task, out_dir / "fig10_contact.png")
        figures = ["fig9_step.png", "fig10_contact.png"]
    doc = {"experiment": "table1", "task": asdict(task), "cforce_method": cfg.cforce.method, "detector": detector,
           "perturbation": asdict(perturb or Perturbation()), "orderings": orderings(res),
           "cforce_torque": "not applied (stiffness only, as in the paper's VST tests)",
           "stiffness": {"k1": cfg.stiffness.k1, "k2": cfg.stiffness.k2},
           "strategies": res, "paper": PAPER, "figures": figures,
           "wall_s": round(time.perf_counter() - t_wall, 2)}
    write_json(out_dir / "results.json", doc)
    (out_dir / "table1.md").write_text(table_markdown(res), encoding="utf-8")
    return doc


def orderings(res: dict[str, dict[str, Any]]) -> dict[str, bool]:
    """The six orderings of Table I that the method predicts (docs/experiments.md), each held or not, strictly
    as measured (no margin turns a failure into a pass); empty when a strategy is missing."""
    if set(res) != set(STRATEGIES):
        return {}
    ov = {k: v["overshoot_pct"] for k, v in res.items()}
    peak = {k: v["peak_force_n"] for k, v in res.items()}
    imp = {k: v["impulse_3s_ns"] for k, v in res.items()}
    free_same = all(abs(ov[k] - ov["MAX"]) <= 0.05
                    and abs(res[k]["mean_error_rad"] - res["MAX"]["mean_error_rad"]) <= 1e-3
                    for k in ("CF-VSTa", "CF-VSTb"))
    return {
        "overshoot MAX < V-VST < MIN": ov["MAX"] < ov["V-VST"] < ov["MIN"],
        "CF-VST = MAX in free motion": free_same,
        "peak highest at MAX": peak["MAX"] >= max(peak.values()),
        "peak lowest at CF-VSTb": min(peak, key=lambda k: peak[k]) == "CF-VSTb",
        "impulse V-VST = MAX (5 %)": abs(imp["V-VST"] - imp["MAX"]) <= 0.05 * imp["MAX"],
        "impulse lowest at CF-VSTb": min(imp, key=lambda k: imp[k]) == "CF-VSTb",
    }


def table_markdown(res: dict[str, dict[str, Any]]) -> str:
    names = list(res)
    rows = ["| metric | " + " | ".join(f"{n} ours / paper" for n in names) + " |",
            "|---|" + "---|" * len(names)]
    labels = {"overshoot_pct": "Overshoot %", "mean_error_rad": "Mean error (rad)", "peak_force_n": "Peak force (N)",
              "impulse_3s_ns": "Impulse 3 s (N s)"}
    for k in METRICS:
        cells = [f"{res[n][k]:.2f} / {PAPER[n][k]:.2f}" if n in PAPER else f"{res[n][k]:.2f}" for n in names]
        rows.append(f"| {labels[k]} | " + " | ".join(cells) + " |")
    return "# Table I: ours (simulation) beside the paper's (real SoftArm)\n\n" + "\n".join(rows) + "\n"


def plot_fig9(free: dict[str, Trace], task: Table1Task, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, axs) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True, height_ratios=[2.2, 1])
    for name, tr in free.items():
        sel = tr.t >= tr.t_step - 0.2
        ts = tr.t[sel] - tr.t_step
        ax.plot(ts, tr.q[sel], color=COLORS.get(name, "0.4"), lw=1.5, label=name,
                ls="--" if name.startswith("CF") else "-")
        axs.plot(ts, tr.pt_pct[sel], color=COLORS.get(name, "0.4"), lw=1.2, ls="--" if name.startswith("CF") else "-")
    first = next(iter(free.values()))
    sel = first.t >= first.t_step - 0.2
    ax.plot(first.t[sel] - first.t_step, first.q_ref[sel], color="0.6", lw=1, ls=":", label="reference")
    ax.set_ylabel("q1 (rad)")
    ax.set_xlim(-0.2, min(2.0, task.free_s))
    ax.set_title("Fig. 9: free step of joint 1 under each VST strategy (CF-VST: nothing in view, so MAX)")
    ax.legend(fontsize=8, ncol=3)
    ax.grid(True, lw=0.3)
    axs.set_ylabel("stiffness (% of MAX)")
    axs.set_xlabel("time from step command (s)")
    axs.set_ylim(0, 105)
    axs.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)


def plot_fig10(hit: dict[str, Trace], task: Table1Task, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, axz, axs) = plt.subplots(3, 1, figsize=(8, 8.5), height_ratios=[2, 1.4, 1])
    for name, tr in hit.items():
        c, ls = COLORS.get(name, "0.4"), "--" if name.startswith("CF") else "-"
        t0 = tr.t_impact if tr.t_impact is not None else tr.t_step
        ax.plot(tr.force_t - t0, tr.force_n, color=c, lw=1.2, ls=ls, label=name)
        axz.plot((tr.force_t - t0) * 1e3, tr.force_n, color=c, lw=1.2, ls=ls)
        sel = tr.t >= tr.t_step - 0.3
        axs.plot(tr.t[sel] - t0, tr.pt_pct[sel], color=c, lw=1.2, ls=ls)
    t_range = (-0.4, task.impulse_window_s)  # the force and stiffness panels share one time range
    ax.set_xlim(*t_range)
    f_all = np.concatenate([tr.force_n for tr in hit.values()]) if hit else np.zeros(1)
    lo, hi = min(-5.0, float(np.min(f_all)) * 1.1), max(10.0, float(np.max(f_all)) * 1.08)
    for a in (ax, axz):
        a.set_ylim(lo, hi)  # every reading in view, negative ones on a grey band that says what they are
        a.axhspan(lo, 0, color="0.92", zorder=0)
    ax.text(0.99, 0.02, "below 0: the spring-mounted plate swinging back past its rest position (no push on "
            "the arm)", transform=ax.transAxes, ha="right", va="bottom", fontsize=7, color="0.35")
    ax.set_ylabel("force plate reading (N)")
    ax.set_title("Fig. 10: the same step into the clamped, spring-mounted force sensor")
    ax.legend(fontsize=8, ncol=3, loc="upper right")
    ax.grid(True, lw=0.3)
    axz.set_xlim(-5, 60)
    axz.set_xlabel("time from impact (ms) — zoom on the first 60 ms")
    axz.set_ylabel("force (N)")
    axz.grid(True, lw=0.3)
    axs.set_xlim(*t_range)
    axs.set_ylim(0, 105)
    axs.set_xlabel("time from impact (s)")
    axs.set_ylabel("stiffness (% of MAX)")
    axs.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)
