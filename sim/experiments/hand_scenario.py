"""One hand-approach run: a point-to-point task while a simulated human hand/forearm enters the workspace.

The hand and forearm are compliant plant obstacles with the ISO/TS 15066 effective masses and stiffnesses
(docs/design.md#safety-references); their kinematic mounts move along a straight line at a given speed, dwell,
and go back. The
controller learns of them only through the simulated depth camera (``sim.runners.vision_lockstep``), the C-Force is
applied (avoidance on) and the stiffness policy sees it. Used by ``softarm experiment hand`` (Fig. 12) and
by the scenario suite.

ISO/TS 15066 check per body region that was touched: the transient limit applies to the peak within
``TRANSIENT_S`` of the first touch, the quasi-static limit to everything after that (a clamp).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.cforce.factory import make_cforce
from controller.config import Config, with_keys
from sim.experiments.arm_common import policy_for
from sim.plant.arm import SoftArmPlant
from sim.plant.contact import Obstacle, ObstacleSpec
from sim.runners.lockstep import LockstepRunner
from sim.runners.vision_lockstep import CamerasStale, SimVision, plant_scene
from sim.scene.shapes import Shape, room, room_static_boxes

FloatArray = NDArray[np.float64]

#: ISO/TS 15066 (docs/design.md#safety-references): transient / quasi-static force (N), effective mass (kg),
#: stiffness (N/m)
ISO: dict[str, dict[str, float]] = {
    "hand": {"transient_n": 280.0, "quasi_static_n": 140.0, "mass_kg": 0.6, "stiffness_npm": 75e3},
    "forearm": {"transient_n": 320.0, "quasi_static_n": 160.0, "mass_kg": 2.0, "stiffness_npm": 40e3},
    "chest": {"transient_n": 280.0, "quasi_static_n": 140.0, "mass_kg": 40.0, "stiffness_npm": 25e3},
}
TRANSIENT_S = 0.5
HAND_RADIUS_M = 0.045
FOREARM_RADIUS_M = 0.04
FOREARM_HALF_M = 0.12
#: stiffness policies the hand runs compare: name -> (policy, min %, max %)
POLICIES: dict[str, tuple[str, float, float]] = {
    "MAX": ("max", 30.0, 100.0),
    "CF-VST": ("cf_vst", 30.0, 100.0),
    "combined": ("combined", 30.0, 100.0),
}


@dataclass(frozen=True)
class HandScenario:
    q_a: tuple[float, float, float] = (0.6, 0.2, 0.1)
    q_b: tuple[float, float, float] = (-0.6, -0.2, -0.1)
    t_move_s: float = 1.3
    hand_from: tuple[float, float] = (0.75, 0.48)
    hand_to: tuple[float, float] = (0.16, 0.48)
    speed_mps: float = 0.5
    t_enter_s: float = 0.0
    dwell_s: float = 2.0
    region: str = "hand"
    """'hand': a hand with its forearm behind it; 'forearm': a forearm alone, broadside to its motion."""
    duration_s: float = 7.0
    seed: int = 1
    exit_m: float = 0.0
    """After going back to ``hand_from`` the hand keeps going this far along the same line (out of the way)."""
    camera_kill_s: float | None = None
    """The camera dies at this time (no frame captured from then on); the service sees vision go stale
    ``perception.stale_after_ms`` later and falls back (docs/supervisor.md). None: the camera works."""
    camera_kill_name: str | None = None
    """With ``camera_kill_s``: only this camera (a name of ``camera:``) dies and the map degrades to the
    others (fused, its last occupancy kept and grown); None: every camera dies."""

    def direction(self) -> FloatArray:
        d = np.subtract(self.hand_to, self.hand_from)
        return np.asarray(d / np.linalg.norm(d), dtype=float)

    def travel_s(self) -> float:
        return float(np.linalg.norm(np.subtract(self.hand_to, self.hand_from))) / self.speed_mps

    def mount(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Lead point of the hand/forearm and its velocity at t: in, dwell, out."""
        p0, p1 = np.asarray(self.hand_from, dtype=float), np.asarray(self.hand_to, dtype=float)
        d, T = self.direction(), self.travel_s()
        t1 = self.t_enter_s
        if t < t1:
            return p0, np.zeros(2)
        if t < t1 + T:
            return p0 + d * self.speed_mps * (t - t1), d * self.speed_mps
        if t < t1 + T + self.dwell_s:
            return p1, np.zeros(2)
        if t < t1 + 2 * T + self.dwell_s:
            return p1 - d * self.speed_mps * (t - t1 - T - self.dwell_s), -d * self.speed_mps
        gone = self.speed_mps * (t - t1 - 2 * T - self.dwell_s)
        if gone < self.exit_m:
            return p0 - d * gone, -d * self.speed_mps
        return p0 - d * self.exit_m, np.zeros(2)


@dataclass
class BodyPart:
    region: str
    obstacle: Obstacle
    offset: FloatArray  # from the lead point to this body's centre
    angle: float


def body_segments(sc: HandScenario, lead: FloatArray | None = None) -> list[tuple[str, FloatArray, FloatArray, float]]:
    """The scenario's body parts as 2-D capsules (region, end a, end b, radius) with the lead point at
    ``lead`` (default: where the body starts, ``hand_from``): the same shapes :func:`_bodies` gives the plant."""
    d = sc.direction()
    p0 = np.asarray(sc.hand_from if lead is None else lead, dtype=float)
    if sc.region == "hand":
        c = p0 - d * (HAND_RADIUS_M + FOREARM_HALF_M + 0.01)
        return [("hand", p0, p0, HAND_RADIUS_M),
                ("forearm", c - d * FOREARM_HALF_M, c + d * FOREARM_HALF_M, FOREARM_RADIUS_M)]
    if sc.region == "forearm":
        n = np.array([-d[1], d[0]]) * (FOREARM_HALF_M + 0.03)
        return [("forearm", p0 - n, p0 + n, FOREARM_RADIUS_M)]
    raise ValueError(f"region must be 'hand' or 'forearm', got {sc.region!r}")


def start_clearance(arm: Any, sc: HandScenario) -> float:
    """Surface distance (m) between the body where it starts (``hand_from``) and the arm at ``q_a``, where the
    run starts it (negative: they overlap). ``arm``: anything with ``joint_positions(q)`` and ``widths``."""
    pts = np.asarray(arm.joint_positions(np.asarray(sc.q_a, dtype=float)), dtype=float)
    radii = np.asarray(arm.widths, dtype=float) / 2.0
    best = math.inf
    for _region, a, b, r in body_segments(sc):
        for i in range(len(radii)):
            best = min(best, _seg_dist(pts[i], pts[i + 1], a, b) - radii[i] - r)
    return best


def _bodies(plant: SoftArmPlant, sc: HandScenario) -> list[BodyPart]:
    d = sc.direction()
    ang = math.atan2(d[1], d[0])
    p0 = np.asarray(sc.hand_from, dtype=float)
    parts: list[BodyPart] = []
    if sc.region == "hand":
        iso, iso_f = ISO["hand"], ISO["forearm"]
        hand = plant.add_obstacle(ObstacleSpec("circle", HAND_RADIUS_M, 0.0, (float(p0[0]), float(p0[1])), 0.0,
                                               iso["mass_kg"], iso["stiffness_npm"], 50.0))
        parts.append(BodyPart("hand", hand, np.zeros(2), 0.0))
        off = -d * (HAND_RADIUS_M + FOREARM_HALF_M + 0.01)
        c = p0 + off
        fore = plant.add_obstacle(ObstacleSpec("capsule", FOREARM_RADIUS_M, FOREARM_HALF_M, (float(c[0]), float(c[1])),
                                               ang, iso_f["mass_kg"], iso_f["stiffness_npm"], 80.0))
        parts.append(BodyPart("forearm", fore, off, ang))
    elif sc.region == "forearm":
        iso_f = ISO["forearm"]
        fore = plant.add_obstacle(ObstacleSpec("capsule", FOREARM_RADIUS_M, FOREARM_HALF_M + 0.03,
                                               (float(p0[0]), float(p0[1])), ang + math.pi / 2, iso_f["mass_kg"],
                                               iso_f["stiffness_npm"], 80.0))
        parts.append(BodyPart("forearm", fore, np.zeros(2), ang + math.pi / 2))
    else:
        raise ValueError(f"region must be 'hand' or 'forearm', got {sc.region!r}")
    return parts


def _seg_dist(p: FloatArray, q: FloatArray, a: FloatArray, b: FloatArray) -> float:
    """Distance between 2-D segments pq and ab (they do not cross in our use; endpoints + projections)."""
    def pt_seg(x: FloatArray, s0: FloatArray, s1: FloatArray) -> float:
        v = s1 - s0
        den = float(v @ v)
        u = 0.0 if den == 0.0 else min(1.0, max(0.0, float((x - s0) @ v) / den))
        return float(np.linalg.norm(x - (s0 + u * v)))

    return min(pt_seg(p, a, b), pt_seg(q, a, b), pt_seg(a, p, q), pt_seg(b, p, q))


def clearance(plant: SoftArmPlant, parts: list[BodyPart]) -> float:
    """True surface-to-surface distance (m) between the arm's links and the body parts (negative: overlap)."""
    pts = plant.joint_positions()
    radii = plant.arm.widths / 2.0
    best = math.inf
    for part in parts:
        ob = part.obstacle
        c = np.asarray(ob.position_m)
        if ob.spec.kind == "circle":
            a = b = c
        else:
            ang = ob.body.angle
            h = ob.spec.half_length_m * np.array([math.cos(ang), math.sin(ang)])
            a, b = c - h, c + h
        for i in range(len(radii)):
            d = _seg_dist(pts[i], pts[i + 1], a, b) - radii[i] - ob.spec.radius_m
            best = min(best, d)
    return best


@dataclass
class HandRun:
    scenario: HandScenario
    method: str
    policy: str
    t: FloatArray
    q: FloatArray
    f_r: FloatArray
    pt_pct: FloatArray
    clearance_m: FloatArray
    force_n: dict[str, tuple[FloatArray, FloatArray]]
    estimated_distance: list[tuple[float, float | None]]
    frames: int
    metrics: dict[str, Any] = field(default_factory=dict)
    fallback: list[tuple[float, str, str]] = field(default_factory=list)
    """(t, fallback mode, hold reason) at every change: what the service's fallback was doing."""


def iso_check(parts: dict[str, tuple[FloatArray, FloatArray]], threshold_n: float = 1.0) -> dict[str, Any]:
    """Per touched region: transient peak (first TRANSIENT_S), quasi-static peak (after), within limits."""
    out: dict[str, Any] = {}
    for region, (t, f) in parts.items():
        idx = np.flatnonzero(f > threshold_n)
        if idx.size == 0:
            continue
        t0 = float(t[idx[0]])
        early = f[(t >= t0) & (t <= t0 + TRANSIENT_S)]
        late = f[t > t0 + TRANSIENT_S]
        lim = ISO[region]
        tr, qs = float(early.max()), float(late.max()) if late.size else 0.0
        out[region] = {"first_contact_s": t0, "transient_peak_n": tr, "quasi_static_peak_n": qs,
                       "transient_limit_n": lim["transient_n"], "quasi_static_limit_n": lim["quasi_static_n"],
                       "within_limits": bool(tr <= lim["transient_n"] and qs <= lim["quasi_static_n"])}
    return out


#: extra damping along F_R, in units of Kd (control.cforce_damping). The slow hand's minimum clearance at
#: beta 0 / 2 / 5 / 10: CF-VST 0.5 / 8.0 / 10.7 / 12.0 cm, MAX 4.8 / 9.4 / 10.0 / 10.6 cm — at 0 the arm
#: bounces off the saturated field and back in (lock-step, grid 32, md; docs/experiments.md)
CFORCE_DAMPING = 5.0
#: control.cforce_leash_rad: with damping 5, the slow hand's clearance at leash 0 / 0.08 / 0.15 rad is
#: CF-VST 10.7 / 13.4 / 16.4 cm (MAX 10.0 / 16.8 / - cm); in real time (``softarm demo``) without it the
#: arm, pinned between a growing PD pull and a saturated F_R, thrashed between the hand and its joint limit
LEASH_RAD = 0.15


#: cforce.taper with K_S 0.6 (untapered: 0.1): F_R no longer steps to the clamp as cells enter the radius.
#: Slow hand, CF-VST (damping 5, leash 0.15): untapered K_S 0.1 -> 16.4 cm, F_R total variation 559 Nm,
#: max 40 Nm (the clamp); tapered K_S 0.1 / 0.3 / 0.6 -> 8.6 / 11.5 / 13.3 cm, variation 75 / 126 / 184 Nm,
#: max 9 / 13 / 14 Nm — smooth enough that the real-time demo stops chattering (docs/experiments.md)
TAPER_KS = 0.6
#: stiffness.k2 (CF-VST, bar Nm) for the tapered field, whose F_R is small when a body first enters the radius:
#: fast strike peak / impulse under CF-VST at K2 1 / 0.2 / 0.05: 464.9 / 458.8 / 458.8 N, 5.45 / 5.07 /
#: 5.07 N s (MAX 465.2 N, 5.44 N s); the slow hand's clearance is 13.2-13.4 cm for all three
CF_VST_K2 = 0.2


def plain_cforce_config(cfg: Config, method: str, ks: float = 0.1,
                        max_force_nm: tuple[float, ...] = (40.0, 20.0, 8.0)) -> Config:
    """The paper's plain field at experiment strength: ``method``, K_S and a clamp that lets F_R balance the
    Arimoto PD (kp * 0.67 rad); no taper, damping or leash (Fig. 11 shows the paper's equilibria with it),
    whatever the defaults say."""
    return replace(cfg, cforce=replace(cfg.cforce, method=method, ks=ks, max_force_nm=max_force_nm, taper=False),
                   control=replace(cfg.control, cforce_damping=0.0, cforce_leash_rad=0.0))


def hand_config(cfg: Config, method: str, ks: float = TAPER_KS, damping: float = CFORCE_DAMPING,
                leash_rad: float = LEASH_RAD, taper: bool = True, k2: float = CF_VST_K2) -> Config:
    """The hand experiments' C-Force: :func:`plain_cforce_config` plus a tapered field, damping along F_R,
    the leash on the PD attractor and CF-VST's K2 for the smaller tapered F_R (docs/control.md)."""
    cfg = plain_cforce_config(cfg, method, ks)
    return replace(cfg, cforce=replace(cfg.cforce, taper=taper),
                   control=replace(cfg.control, cforce_damping=damping, cforce_leash_rad=leash_rad),
                   stiffness=replace(cfg.stiffness, k2=k2))


#: the safety layers a hand run can have on top of the paper's avoidance (docs/safety.md): none ("paper"),
#: contact detection + reaction, SSM + PFL + pre-emptive softening, or all of them
SAFETY_VARIANTS: dict[str, dict[str, bool]] = {
    "paper": {"contact_detection": False, "ssm": False, "pfl": False, "preemptive_stiffness": False},
    "detect": {"contact_detection": True, "ssm": False, "pfl": False, "preemptive_stiffness": False},
    "ssm": {"contact_detection": False, "ssm": True, "pfl": True, "preemptive_stiffness": True},
    "all": {"contact_detection": True, "ssm": True, "pfl": True, "preemptive_stiffness": True},
    # everything, with SSM moving the arm off a moving body's line of travel instead of stopping on it
    "evade": {"contact_detection": True, "ssm": True, "pfl": True, "preemptive_stiffness": True, "ssm_evade": True},
    # the shipped default since session 11: contact detection and the reference yielding to a tracked body
    # (safety.yield_near_standing / yield_near_moving / yield_near_lead come from the config: on by default)
    "yield": {"contact_detection": True, "ssm": False, "pfl": False, "preemptive_stiffness": False,
              "yield_to_bodies": True},
}


def safety_config(cfg: Config, variant: str) -> Config:
    """``cfg`` with the safety functions of ``variant`` (a key of :data:`SAFETY_VARIANTS`) on, the others off."""
    if variant not in SAFETY_VARIANTS:
        raise ValueError(f"safety variant must be one of {', '.join(SAFETY_VARIANTS)}, got {variant!r}")
    # a switch a variant does not name is off (ssm_evade, yield_to_bodies: only the variant named after it)
    v = SAFETY_VARIANTS[variant]
    return replace(cfg, safety=replace(cfg.safety, contact_detection=v["contact_detection"], ssm=v["ssm"],
                                       pfl=v["pfl"], preemptive_stiffness=v["preemptive_stiffness"],
                                       ssm_evade=v.get("ssm_evade", False),
                                       yield_to_bodies=v.get("yield_to_bodies", False)))


def with_room_static_scene(cfg: Config) -> Config:
    """``cfg`` with the room's table and wall as the configured static scene (``perception.static_boxes``),
    as a deployment writes it, unless ``cfg`` configures its own: the separation the safety layer reads is
    then to the hand and forearm, not to the table (without it every seen point is a "body")."""
    if cfg.perception.static_boxes:
        return cfg
    return replace(cfg, perception=replace(cfg.perception, static_boxes=room_static_boxes()))


def run_hand(cfg: Config, sc: HandScenario, method: str, policy: str, index: Any, *, keep_trace: bool = True,
             tol_rad: float = 0.05, params: Mapping[str, Any] | None = None,
             camera_only: list[Shape] | None = None, safety: str = "paper") -> HandRun:
    """Run one scenario; ``cfg`` must already carry the experiment grid (``experiment_config``). ``params``:
    dotted config keys set over :func:`hand_config`'s settings (``softarm tune`` searches them).
    ``camera_only``: extra shapes the camera sees but the physics does not (benchmarks/grey_policy.py).
    ``safety`` picks the safety layers first (:data:`SAFETY_VARIANTS`; "paper": the paper's avoidance alone)."""
    cfg = with_keys(safety_config(hand_config(cfg, method), safety), params or {})
    cfg = with_room_static_scene(cfg)
    pol, lo, hi = POLICIES[policy]
    period = 1.0 / cfg.loop.rate_hz
    plant = SoftArmPlant(cfg, seed=sc.seed, q0=sc.q_a)
    parts = _bodies(plant, sc)
    runner = LockstepRunner(cfg, plant=plant, cforce=make_cforce(cfg.cforce),
                            stiffness=policy_for(cfg, pol, lo, hi, period), record_s=sc.duration_s + 1.0)
    vision = SimVision(cfg, plant_scene(plant, [*room(), *(camera_only or [])]), lambda: plant.q,
                       lambda: runner.service.estimator.q, seed=sc.seed, index=index)
    if sc.camera_kill_s is not None:
        if sc.camera_kill_name is not None:  # one camera dies, the others go on: vision stays up on them
            vision.drop_camera(sc.camera_kill_name, sc.camera_kill_s)
        else:
            vision.stop_at = sc.camera_kill_s
        runner.service.perception = CamerasStale(vision, cfg.perception.stale_after_ms * 1e-3)
    else:
        runner.service.perception = vision
    clear: list[float] = []
    modes: list[tuple[float, str, str]] = []
    svc = runner.service

    def watch_modes(t: float) -> None:
        m = (svc.fallback.mode, svc.hold.reason)
        if not modes or modes[-1][1:] != m:
            modes.append((t, *m))

    def move_hand(t: float) -> None:
        p, v = sc.mount(t)
        for part in parts:
            c = p + part.offset
            part.obstacle.move_to((float(c[0]), float(c[1])), (float(v[0]), float(v[1])), part.angle)

    runner.hooks.append(move_hand)
    runner.hooks.append(vision.hook)
    runner.hooks.append(lambda _t: clear.append(clearance(plant, parts)))
    runner.hooks.append(watch_modes)
    try:
        runner.start()
        runner.service.move_to(np.asarray(sc.q_a))
        while runner.t < sc.t_move_s:
            runner.step()
        runner.service.move_to(np.asarray(sc.q_b))
        while runner.t < sc.duration_s:
            runner.step()
        rec = runner.recorder
        t = rec.series("t").copy()
        n = len(t)
        cl = np.asarray(clear[-n:]) if len(clear) >= n else np.concatenate([np.full(n - len(clear), np.inf), clear])
        forces = {p.region: p.obstacle.history.arrays() for p in parts}
        run = HandRun(sc, method, policy, t, rec.series("q").copy(), rec.series("f_r").copy(),
                      rec.series("pt").copy() * (100.0 / cfg.pressure.pt_max_bar), cl, forces,
                      [(e["t"], e["min_distance_m"]) for e in vision.log], vision.processed, fallback=modes)
        run.metrics = hand_metrics(run, np.asarray(sc.q_b), tol_rad)
        # grey (hidden) share of the C-space per processed frame: what a second camera shrinks
        cells = float(cfg.perception.grid) ** len(cfg.robot.links)
        grey = np.asarray([e["occluded"] / cells for e in vision.log]) if vision.log else np.zeros(1)
        run.metrics.update(cameras=len(cfg.cameras), grey_share_mean=float(grey.mean()),
                           grey_share_max=float(grey.max()))
        run.metrics.update(safety_metrics(runner.service, forces))
        bc = runner.service.blind_contact  # vision lost: contacts the blind guard floated off (issue 20)
        run.metrics.update(blind_contacts=0 if bc is None else bc.contacts,
                           blind_first_contact_s=None if bc is None or bc.first_t != bc.first_t else bc.first_t)
        if not keep_trace:
            run.force_n = {}
        return run
    finally:
        runner.close()


def hand_metrics(run: HandRun, q_b: FloatArray, tol: float) -> dict[str, Any]:
    peak = {k: float(f.max()) if f.size else 0.0 for k, (_t, f) in run.force_n.items()}
    impulse = {}
    for k, (t, f) in run.force_n.items():
        impulse[k] = float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(t))) if t.size > 1 else 0.0
    contact = any(v > 1.0 for v in peak.values())
    err = np.max(np.abs(run.q - q_b), axis=1)
    after = np.flatnonzero((run.t >= run.scenario.t_move_s) & (err < tol))
    iso = iso_check(run.force_n)
    return {
        "contact": contact,
        "min_clearance_m": float(np.min(run.clearance_m)),
        "peak_force_n": max(peak.values()) if peak else 0.0,
        "impulse_ns": sum(impulse.values()),
        "peak_force_by_region_n": peak,
        "iso": iso,
        "within_iso": all(v["within_limits"] for v in iso.values()),
        "time_to_target_s": float(run.t[after[0]] - run.scenario.t_move_s) if after.size else None,
        "max_f_r_nm": [float(x) for x in np.max(np.abs(run.f_r), axis=0)],
        "min_stiffness_pct": float(np.min(run.pt_pct[run.t >= max(0.3, min(run.scenario.t_move_s,
                                                                         run.scenario.t_enter_s))])),
        "camera_frames": run.frames,
        "camera_kill_s": run.scenario.camera_kill_s,
        "camera_kill_name": run.scenario.camera_kill_name,
        "t_min_clearance_s": float(run.t[int(np.argmin(run.clearance_m))]) if run.t.size else None,
        "held_s": _held_s(run),
        "fallback_modes": sorted({m for _t, m, _h in run.fallback if m}),
        "hold_reasons": sorted({h for _t, _m, h in run.fallback if h}),
    }


def _held_s(run: HandRun) -> float:
    """Total time the reference was held (any reason)."""
    total, end = 0.0, float(run.t[-1]) if run.t.size else 0.0
    for i, (t, _m, h) in enumerate(run.fallback):
        if h:
            nxt = run.fallback[i + 1][0] if i + 1 < len(run.fallback) else end
            total += nxt - t
    return round(total, 4)


def safety_metrics(svc: Any, forces: dict[str, tuple[FloatArray, FloatArray]],
                   threshold_n: float = 1.0) -> dict[str, Any]:
    """What the safety layer did: its contact events, and the detection delay after the first touch (the
    first force above ``threshold_n`` on any body part, or the controller's start if it touched before) —
    None without touch or detection."""
    events = [e for e in svc.safety.events if "link" in e]
    touch = [float(t[np.flatnonzero(f > threshold_n)[0]]) for t, f in forces.values() if np.any(f > threshold_n)]
    t_touch = min(touch) if touch else None
    runs = [t for t, st, _ in svc.supervisor.transitions if st.value == "running"]
    if t_touch is not None and runs and t_touch < runs[0]:
        t_touch = runs[0]  # touching before the controller runs (a body placed on the arm): onset = start
    after = [e["t"] for e in events if t_touch is not None and e["t"] >= t_touch - 0.05]
    before = [e["t"] for e in events if t_touch is None or e["t"] < t_touch - 0.05]
    return {"contact_events": events, "resumes": [e for e in svc.safety.events if "resumed" in e],
            "first_touch_s": t_touch,
            "detection_delay_s": (after[0] - t_touch) if after and t_touch is not None else None,
            "detections_without_touch": len(before)}


def scenario_dict(sc: HandScenario) -> dict[str, Any]:
    return asdict(sc)
