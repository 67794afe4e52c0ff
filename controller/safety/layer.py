"""The safety layer the loop calls every running cycle: contact detection and reaction, speed and separation
monitoring (SSM), power and force limiting (PFL) and pre-emptive softening (docs/safety.md).

Two calls from ``ControllerService._control``: :meth:`SafetyLayer.step` before the reference is evaluated
(observer, detector, reaction stages, the reference's speed scale — all through the trajectory's own
methods: ``hold``, ``move_to``, ``set_rate``), and :meth:`SafetyLayer.limit` once tau and P_t are computed
(float: tau = G(q) only; reacting: P_t at most the reaction stiffness; pre-emptive P_t cap).

Reaction stages (``safety.reaction``, run in order; only ``retract`` ends by itself):
``retract`` moves ``retract_rad`` along the residual (the direction the contact pushes: the arm yields),
``hold`` stops the reference where the arm is, ``float`` leaves gravity compensation alone. All at the
reaction stiffness. A hold still pressed for ``hold_escalate_s`` turns to float (a clamp is let go); a new
contact during a reaction starts the stages again from where the arm is. The task resumes on the operator's
``resume`` or by itself once the contact has been clear for ``resume_clear_s`` and the separation (when
perception measures one) is above ``resume_clear_m``.

SSM: S_p(v_r) = v_h (T_r + T_s) + v_r T_r + B(v_r) + C + Z_d + Z_r with B(v_r) = B v_r / v_nom (the measured
full-speed stopping distance B scaled down, conservative for a braking distance growing with v^2); the
largest v_r with separation >= S_p(v_r) sets the reference's speed scale v_r / v_nom, 0 (protective stop)
below S_p(0); v_h is the measured approach speed, ``human_speed_mps`` (1.6) when there is none. T_r =
camera latency + one frame + processing + two loop periods + valve dead time. Separation unknown with a
perception source attached (no snapshot yet, or no separation in it): ``unknown_speed_scale``.

SSM evasion (``safety.ssm_evade``): a protective stop waits where the arm is, which for a body moving
towards a point of the arm's path is where the body is going. For the nearest tracked body moving at
``evade_min_speed_mps`` or more, the layer instead finds the arm's point nearest the body's line of travel
(:func:`path_offset`: the track's nearest point and velocity, ahead of the body) and, when that point is
within ``evade_clear_m`` of the line, moves the arm off it (:func:`evasion_step`: along the line's normal
on the side the point already is, damped least squares through the point's Jacobian) at full rate, then
goes back to the task once SSM is clear; a line that misses the arm by ``evade_clear_m`` while the arm's
motion does not head into it stops nothing (``off_path``); heading into it: the protective stop.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.config import Config
from controller.control.actuator import MuscleModel
from controller.control.arm_model import ArmModel
from controller.control.trajectory import PointToPoint
from controller.safety.contact import ContactDetector, ContactEvent, MomentumObserver
from controller.safety.iso import pfl_max_speed

FloatArray = NDArray[np.float64]
RETRACT_LIMIT_MARGIN_RAD = 0.05


@dataclass(frozen=True)
class Separation:
    """What the layer knows of the nearest body: distance (m), approach speed (m/s), nearest link."""

    distance_m: float | None
    approach_mps: float | None
    nearest_link: int | None
    measured: bool  # True: separation_m from perception; False: the nearest seen point (fallback)


def separation_of(snap: Any) -> Separation:
    """The snapshot's separation fields when it has them (``separation_m``, ``approach_mps``,
    ``nearest_link``; None = unknown), else its nearest seen point ``min_distance_m``."""
    if snap is None:
        return Separation(None, None, None, False)
    sep = getattr(snap, "separation_m", None)
    if sep is not None and not math.isnan(sep):  # inf: the tracker ran and saw no body
        app = getattr(snap, "approach_mps", None)
        link = getattr(snap, "nearest_link", None)
        # a degraded static/dynamic split (e.g. no background learned) makes every seen point a "body": the
        # distance is then the nearest seen point — used for SSM, not as a body's separation (resume, softening)
        body = not tuple(getattr(snap, "scene_status", ()) or ())
        return Separation(float(sep), None if app is None or not math.isfinite(app) else float(app),
                          None if link is None else int(link), body)
    md = getattr(snap, "min_distance_m", None)
    return Separation(float(md) if md is not None and math.isfinite(md) else None, None, None, False)


#: points per link where :func:`path_offset` looks for the arm's point nearest a body's line of travel
EVADE_SAMPLES = 9
#: an arm point more than this behind the body's nearest point (against its velocity) is not on its way
EVADE_BEHIND_M = 0.05
#: damping (m) of the point Jacobian's least-squares inverse in :func:`evasion_step` (near a singularity
#: the step shrinks instead of exploding)
EVADE_DAMPING_M = 0.1
YIELD_STEPS = 11
"""Instants of the yield's look-ahead (0 to ``safety.yield_horizon_s``)."""
YIELD_EVERY = 5
"""Cycles between two yield decisions when no new snapshot came (each is a look-ahead per moving track)."""
NEAR_STANDING_MIN_FRAMES = 5
"""Frames a track must have been seen before ``safety.yield_near_standing`` takes its low speed for standing:
a newborn track has no velocity yet (0), whatever the body does."""


def link_samples(arm: ArmModel, q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """:data:`EVADE_SAMPLES` points along each link at ``q``: (their fractions along the link, the points
    (n, EVADE_SAMPLES, 2), world x-y)."""
    pts = arm.joint_positions(q)
    s = np.linspace(0.0, 1.0, EVADE_SAMPLES)
    return s, pts[:-1, None, :] + s[None, :, None] * (pts[1:] - pts[:-1])[:, None, :]


def damped_step(jac: FloatArray, dx: FloatArray) -> FloatArray:
    """The joint step that moves a point by ``dx`` (world x-y) through its 2 x n Jacobian ``jac``: damped least
    squares (:data:`EVADE_DAMPING_M`), so that near a singularity the step shrinks instead of exploding."""
    return np.asarray(jac.T @ np.linalg.solve(jac @ jac.T + EVADE_DAMPING_M ** 2 * np.eye(2), dx), dtype=float)


def path_offset(arm: ArmModel, q: FloatArray, p: FloatArray, v: FloatArray
                ) -> tuple[int, float, FloatArray, FloatArray] | None:
    """The arm's point nearest the line a body at ``p`` moving at ``v`` (world x-y, m and m/s) travels, among
    the points ahead of it: (link, fraction along the link, the point, its offset from the line perpendicular
    to ``v``); None when no point of the arm lies ahead (or ``v`` is zero)."""
    speed = float(np.hypot(v[0], v[1]))
    if speed <= 0.0:
        return None
    u = np.asarray(v[:2], dtype=float) / speed
    s, x = link_samples(arm, q)
    r = x - np.asarray(p[:2], dtype=float)
    along = r @ u
    perp = r - along[..., None] * u
    dist = np.hypot(perp[..., 0], perp[..., 1])
    dist[along < -EVADE_BEHIND_M] = np.inf
    k = int(np.argmin(dist))
    link, i = divmod(k, EVADE_SAMPLES)
    if not math.isfinite(float(dist[link, i])):
        return None
    return link, float(s[i]), x[link, i].copy(), perp[link, i].copy()


def evasion_step(arm: ArmModel, q: FloatArray, p: FloatArray, v: FloatArray, lead_s: float, clear_m: float,
                 task_dq: FloatArray, max_rad: float) -> tuple[str, FloatArray | None]:
    """What SSM does about a body at ``p`` moving at ``v``: ('evade', dq) when the arm's point nearest the
    body's line of travel is within ``clear_m`` of it — the joint step that moves that point ``clear_m``
    away from where the body will be ``lead_s`` from now (down the gradient of the separation to the
    predicted position: off the line and ahead along it, as far as the point's Jacobian allows; straight off
    the line when the body will be past the point by then), at most
    ``max_rad`` on any joint; ('away', None) — that point is within ``clear_m`` of the line but the task's
    motion ``task_dq`` already takes it away from the predicted position (carry on); ('off_path', None) —
    the line misses the arm by ``clear_m`` and the task does not take that point towards it; ('stop', None) —
    it misses, but the task heads into it."""
    hit = path_offset(arm, q, p, v)
    if hit is None:
        return "off_path", None
    link, s, x, off = hit
    d = float(np.hypot(off[0], off[1]))
    jac = arm.point_jacobian(q, link, s)
    heading = jac @ np.asarray(task_dq, dtype=float)
    if d >= clear_m:
        return ("off_path" if float(off @ heading) >= 0.0 else "stop"), None
    speed = float(np.hypot(v[0], v[1]))
    u = np.asarray(v[:2], dtype=float) / speed
    ahead = float((x - np.asarray(p[:2], dtype=float)) @ u)
    # away from the predicted position while it is still short of the point; once the body will be past the
    # point before the arm can react, only off its line helps
    g = x - (np.asarray(p[:2], dtype=float) + lead_s * speed * u) if lead_s * speed < ahead else off.copy()
    norm = float(np.hypot(g[0], g[1]))
    if norm > 1e-6:
        g /= norm
    else:  # on the line: off it, on the side the task takes the point
        g = np.array([-u[1], u[0]])
        if float(g @ heading) < 0.0:
            g = -g
    if float(g @ heading) > 0.0:
        # the task already takes the point away from the body: carry on at full speed (a new segment would
        # start from rest, braking the arm where the body is going)
        return "away", None
    dq = damped_step(jac, clear_m * g)
    big = float(np.max(np.abs(dq)))
    if big > max_rad > 0.0:
        dq *= max_rad / big
    return "evade", np.asarray(dq, dtype=float)


def nearest_arm_point(arm: ArmModel, q: FloatArray, p: FloatArray) -> tuple[int, float, FloatArray, float]:
    """The arm's point nearest ``p`` (world x-y, m) among :data:`EVADE_SAMPLES` points per link: (link,
    fraction along it, the point, its centre-line distance from ``p``)."""
    s, x = link_samples(arm, q)
    r = x - np.asarray(p[:2], dtype=float)
    dist = np.hypot(r[..., 0], r[..., 1])
    k = int(np.argmin(dist))
    link, i = divmod(k, EVADE_SAMPLES)
    return link, float(s[i]), x[link, i].copy(), float(dist[link, i])


def arm_clearance(arm: ArmModel, qs: FloatArray, pts: FloatArray) -> FloatArray:
    """(k,) the arm's clearance (segment distance minus half the link width, world x-y, m) at configurations
    ``qs`` (k, n) from the points ``pts`` (k, m, 2), the nearest link and point at each of the k."""
    joints = arm.joint_positions_many(qs)
    a = joints[:, :-1, None, :]
    ab = (joints[:, 1:] - joints[:, :-1])[:, :, None, :]
    ap = pts[:, None, :, :] - a
    t = np.clip(np.sum(ap * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-12), 0.0, 1.0)
    d = np.linalg.norm(ap - t[..., None] * ab, axis=-1) - 0.5 * arm.widths[None, :, None]
    return np.asarray(d.min(axis=(1, 2)), dtype=float)


def yield_look_ahead(arm: ArmModel, q_go: FloatArray, q_stand: FloatArray, body: FloatArray, v: FloatArray,
                     taus: FloatArray) -> tuple[float, float]:
    """The least clearance over the look-ahead ``taus`` (s from now, k) between a body whose points ``body``
    (m, 2) move at ``v`` (world x-y) and the arm going on with the task (``q_go``, k x n) or standing
    (``q_stand``, k x n): (going on, standing)."""
    pts = body[None, :, :] + taus[:, None, None] * v[None, None, :]
    k = len(taus)
    c = arm_clearance(arm, np.concatenate([q_go, q_stand]), np.concatenate([pts, pts]))  # one pass for both
    return float(c[:k].min()), float(c[k:].min())


def backoff_step(arm: ArmModel, q: FloatArray, p: FloatArray, v: FloatArray, t_r: float,
                 keep_m: float = 0.0) -> FloatArray:
    """The joint step that moves the arm's point nearest ``p`` back along the separation by what a body at
    ``p`` moving at ``v`` closes in ``t_r``, or by what brings its clearance (centre-line distance less half the
    link's width) up to ``keep_m`` if that is more (damped least squares through that point's Jacobian)."""
    link, s, x, d = nearest_arm_point(arm, q, p)
    if d < 1e-9:
        return np.zeros(len(q))
    n = (x - p) / d
    jac = arm.point_jacobian(q, link, s)
    back = max(0.0, float(v @ n) * t_r, keep_m - (d - 0.5 * float(arm.widths[link]))) * n
    return damped_step(jac, back)


def too_late_to_stop(distance_m: float, v_h: float, t_stop_s: float) -> bool:
    """A body closing at ``v_h`` covers ``distance_m`` before a protective stop taking ``t_stop_s`` (reaction +
    stopping time) has ended: the stop would leave the arm braking where the body is going."""
    return v_h > 0.0 and distance_m / v_h < t_stop_s


class ResidualStats:
    """|r_j| over every new observer sample while running (a joint at its hard stop counts as 0, as for the
    detector): count, maximum and a histogram in steps of 1/50 of the threshold (p99 from it) — a few float
    operations per cycle, for ``status.safety.residual``."""

    BINS = 50  # per threshold; the last bin collects everything beyond 2x

    def __init__(self, threshold_nm: tuple[float, ...]) -> None:
        self.thr = [float(x) for x in threshold_nm]
        self.n = 0
        self.max = [0.0] * len(self.thr)
        self.hist = [[0] * (2 * self.BINS + 1) for _ in self.thr]
        self._t = math.nan

    def add(self, t: float, r: FloatArray, usable: list[bool] | None = None) -> None:
        """One sample; ``usable[j]`` False: joint j is at its hard stop, where the detector ignores it (the
        stop's reaction is an external torque), so it is not counted here either."""
        if t == self._t:
            return
        self._t = t
        self.n += 1
        top = 2 * self.BINS
        for j, x in enumerate(r.tolist()):
            a = abs(x) if usable is None or usable[j] else 0.0
            if a > self.max[j]:
                self.max[j] = a
            k = int(a / self.thr[j] * self.BINS)
            self.hist[j][k if k < top else top] += 1

    def percentile_nm(self, pct: float) -> list[float]:
        """Upper edge of the bin holding the pct-th percentile (an upper bound, 1/50 threshold resolution)."""
        out = []
        for j, h in enumerate(self.hist):
            need, acc, top = pct / 100.0 * self.n, 0, len(h) - 1
            for i, c in enumerate(h):
                acc += c
                if acc >= need:
                    top = i
                    break
            out.append(min((top + 1) / self.BINS * self.thr[j], self.max[j]))
        return out

    def summary(self) -> dict[str, Any]:
        return {"samples": self.n, "max_nm": [round(x, 3) for x in self.max],
                "p99_nm": [round(x, 3) for x in self.percentile_nm(99.0)] if self.n else None,
                "threshold_nm": self.thr}


class SafetyLayer:
    def __init__(self, cfg: Config, arm: ArmModel, muscles: MuscleModel, period_s: float) -> None:
        s = self.cfg = cfg.safety
        self.arm, self.period = arm, period_s
        # a feedback gap: more than 2.5 loop periods between encoder samples (two SYNCs unanswered)
        self.observer = MomentumObserver(arm, muscles, cfg.robot.damping_max_nms, cfg.pressure.pt_max_bar,
                                         s.observer_gain_per_s, gap_s=2.5 * period_s,
                                         settle_s=s.observer_settle_s,
                                         velocity_filter_hz=cfg.control.velocity_filter_hz) \
            if s.contact_detection else None
        self.detector = ContactDetector(s.contact_threshold_nm, s.contact_release_ratio, arm.limits,
                                        s.contact_limit_margin_rad, s.contact_confirm_samples,
                                        s.contact_inertia_uncertainty)
        self.residual = np.zeros(arm.n)
        self.stats = ResidualStats(s.contact_threshold_nm)
        self.pt_max = cfg.pressure.pt_max_bar
        self.pt_react = self.pt_max * s.reaction_stiffness_pct / 100.0
        self.pt_cap = math.inf
        self.reaction = ""          # the stage running now ('' = none)
        self._stage = 0
        self._stage_t0 = 0.0
        self._saved_target: FloatArray | None = None
        self._clear_since = math.nan
        self._resume_now = False
        self.last_event: ContactEvent | None = None
        self.events: deque[dict[str, Any]] = deque(maxlen=32)
        # SSM / PFL
        c = cfg.camera
        self.t_r = c.latency_ms / 1e3 + 1.0 / c.rate_hz + s.processing_s + 2.0 * period_s + \
            cfg.plant.valve_dead_time_s
        reach_out = np.cumsum(arm.lengths[::-1])[::-1]  # joint j to the tip
        self.v_nom = float(np.sum(np.asarray(cfg.control.max_velocity_radps) * reach_out))
        self.speed_scale = 1.0
        self.ssm_state = "off"
        self.s_p = math.nan
        self.separation = Separation(None, None, None, False)
        self._lim = np.asarray(arm.limits, dtype=float) - RETRACT_LIMIT_MARGIN_RAD
        self._pfl_cache: tuple[int, int | None, float] = (-1, None, 1.0)
        self._tracks: tuple[Any, ...] = ()
        self._snap_stamp = 0.0
        self._evade_saved: FloatArray | None = None  # the task's target while evading (None: not evading)
        self._yield_saved: FloatArray | None = None  # the task's target while yielding to a body (None: not)
        # the body yielded to: its point, velocity and the clearance to back off to (0: by its closing alone)
        self._yield_body: tuple[FloatArray, FloatArray, float] | None = None
        self._yield_stamp, self._yield_n = -1.0, 0
        self.yielding = False
        # tracks older than this are the vision-lost fallback's to act on, not the yield's (it would move the
        # arm on a body extrapolated from its last frame, past the fallback's hold)
        self._tracks_stale_s = cfg.perception.stale_after_ms * 1e-3

    @property
    def reacting(self) -> bool:
        return bool(self.reaction)

    @property
    def backing_off(self) -> bool:
        """Yielding to a standing body near the arm (``yield_near_standing``): backing the arm off it."""
        return self.yielding and self._yield_body is not None and self._yield_body[2] > 0.0

    # ------------------------------------------------------------------ per cycle
    def step(self, now: float, q: FloatArray, qd: FloatArray, p_ag: FloatArray, p_ant: FloatArray,
             traj: PointToPoint, snap: Any, perception_attached: bool, defer: bool = False,
             sample_t: float = math.nan) -> ContactEvent | None:
        """Observer, detection, reaction stages and the reference's speed scale; the new contact (or None).
        ``defer``: a driven joint has not moved at all for a while (the motion check's window is open): a
        stuck encoder or a blocked joint, which the motion check faults on — the contact is recorded but no
        reaction starts, since a reaction's new reference would restart that check and hide the fault.
        ``sample_t``: when q and qd were sampled (the estimator's stamp); the observer runs on that clock."""
        ev = None
        if self.observer is not None:
            ts = sample_t if sample_t == sample_t else now
            r = self.observer.update(ts, q, qd, p_ag, p_ant)
            self.residual[:] = r
            # the residual's own time: a value held through a bridge is not a new sample for the confirmation
            ev = self.detector.update(now, r, q, self.observer.r_time, self.observer.inertial)
            self.stats.add(ts, r, self.detector.usable(q))
        if ev is not None:
            if defer:
                self.events.append({"t": round(ev.t, 4), "link": ev.link + 1, "joint": ev.joint + 1,
                                    "residual_nm": [round(x, 3) for x in ev.residual_nm],
                                    "reaction": "none (a driven joint is not moving: left to the motion check)"})
            else:
                self._on_contact(ev, now, q, traj)
        self.separation = separation_of(snap) if perception_attached else Separation(None, None, None, False)
        self._tracks = tuple(getattr(snap, "tracks", ()) or ()) if perception_attached else ()
        self._snap_stamp = float(getattr(snap, "stamp", now)) if self._tracks else now
        if self.reaction:
            self._run_stages(now, q, traj)
        self._yield(now, q, traj)
        self._speed(now, q, traj, perception_attached)
        self._preempt()
        return ev

    def limit(self, tau: FloatArray, pt: FloatArray, gravity: FloatArray) -> None:
        """Reaction and pre-emptive limits on this cycle's tau and P_t (in place)."""
        if self.reaction == "float":
            tau[:] = gravity
        cap = self.pt_cap
        if self.reaction:
            cap = min(cap, self.pt_react)
        if cap < math.inf:
            np.minimum(pt, cap, out=pt)

    # ------------------------------------------------------------------ reactions
    def _on_contact(self, ev: ContactEvent, now: float, q: FloatArray, traj: PointToPoint) -> None:
        if not self.reaction:
            self._saved_target = self._task_target(traj)
        self._evade_saved = self._yield_saved = None
        self.yielding = False
        self.last_event = ev
        self.events.append({"t": round(ev.t, 4), "link": ev.link + 1, "joint": ev.joint + 1,
                            "residual_nm": [round(x, 3) for x in ev.residual_nm], "reaction": self.cfg.reaction[0]})
        self._start_stage(0, now, q, traj)

    def _task_target(self, traj: PointToPoint) -> FloatArray:
        """The task's target: the reference's own, or the one an evasion or a yield set aside."""
        for saved in (self._evade_saved, self._yield_saved):
            if saved is not None:
                return saved.copy()
        return traj.target.copy()

    def _start_stage(self, i: int, now: float, q: FloatArray, traj: PointToPoint) -> None:
        self._stage, self._stage_t0 = i, now
        self.reaction = stage = self.cfg.reaction[i]
        self._clear_since = math.nan
        traj.set_rate(1.0, now)
        traj.hold(q, now)
        if stage == "retract":
            r = self.residual
            norm = float(np.linalg.norm(r))
            if norm > 0.0 and self.cfg.retract_rad > 0.0:
                # along the residual, short of the joint limits, and never back against it (a joint already
                # beyond the margin stays where it is rather than being pulled into the contact)
                traj.move_to(self._step_within_limits(q, self.cfg.retract_rad * r / norm), now)

    def _step_within_limits(self, q: FloatArray, step: FloatArray) -> FloatArray:
        """q + step, short of the joint limits, and never back against the step (a joint already beyond the
        margin stays where it is rather than being pulled the other way)."""
        return np.where(step > 0.0, np.maximum(q, np.minimum(q + step, self._lim)),
                        np.minimum(q, np.maximum(q + step, -self._lim)))

    def _run_stages(self, now: float, q: FloatArray, traj: PointToPoint) -> None:
        stage = self.reaction
        if stage == "retract" and traj.done(now) and self._stage + 1 < len(self.cfg.reaction):
            # the next stage starts at the retract's goal, not at the measured q: a joint that did not move
            # (stuck encoder, blocked joint) keeps its error, and the motion check still catches it
            self._start_stage(self._stage + 1, now, traj.target.copy(), traj)
        elif stage == "hold" and self.detector.active and self.cfg.hold_escalate_s > 0.0 and \
                now - self._stage_t0 >= self.cfg.hold_escalate_s:
            self.reaction = "float"
        if self.reaction == "float":
            traj.hold(q, now)  # the reference follows the arm: no jump when it resumes
        # resume: the operator's command, or clear (no contact, separation known and large) long enough
        sep = self.separation.distance_m
        # the separation counts only when it is a body's (the nearest seen point is often the table)
        clear = not self.detector.active and (not self.separation.measured or
                                              sep is not None and sep >= self.cfg.resume_clear_m)
        if not clear:
            self._clear_since = math.nan
        elif self._clear_since != self._clear_since:
            self._clear_since = now
        auto = self.cfg.resume_clear_s > 0.0 and clear and now - self._clear_since >= self.cfg.resume_clear_s
        if self._resume_now or auto:
            self._resume(now, q, traj, "operator" if self._resume_now else "clear")

    def request_resume(self) -> tuple[bool, str]:
        """The operator's resume (applied by the next cycle); refused while the contact is still there."""
        if not self.reaction:
            return False, "no contact reaction to resume from"
        if self.detector.active:
            return False, "contact still detected (residual above the release level)"
        self._resume_now = True
        return True, ""

    def operator_move(self) -> None:
        """The operator sent a new move: it ends a contact reaction (the move is the resume)."""
        if self.reaction:
            self.events.append({"t": None, "resumed": "move command"})
            self.reaction, self._resume_now, self._saved_target = "", False, None
        self._evade_saved = self._yield_saved = None
        self.yielding = False

    def _resume(self, now: float, q: FloatArray, traj: PointToPoint, why: str) -> None:
        self._resume_now = False
        self.reaction = ""
        self.events.append({"t": round(now, 4), "resumed": why})
        traj.hold(q, now)
        if self._saved_target is not None:
            traj.move_to(self._saved_target, now)
        self._saved_target = None

    def reset(self) -> None:
        """Forget reactions and the observer's history (after a stop, fault or reset)."""
        self.reaction, self._resume_now, self._saved_target = "", False, None
        self._evade_saved = self._yield_saved = None
        self.yielding = False
        self.detector.reset()
        if self.observer is not None:
            self.observer.reset()

    # ------------------------------------------------------------------ reporting (telemetry thread copies)
    def telemetry(self) -> dict[str, Any]:
        sep = self.separation.distance_m
        # the thresholds the detector judged this sample by (static + the inertial term): what |r| is read against
        thr = np.asarray(self.detector.on, dtype=float) if self.observer is not None else None
        return {"reaction": self.reaction, "contact": self.detector.active, "residual_nm": self.residual.copy(),
                "contact_threshold_nm": thr,
                "ssm": self.ssm_state, "safety_speed_scale": self.speed_scale,
                "ssm_distance_m": math.nan if sep is None else sep, "protective_distance_m": self.s_p}

    def status(self) -> dict[str, Any]:
        s = self.cfg
        return {"contact_detection": s.contact_detection, "reaction": list(s.reaction),
                "reacting": self.reaction or None, "contact": self.detector.active, "ssm": self.ssm_state,
                "yielding": self.yielding, "backing_off": self.backing_off,
                "speed_scale": round(self.speed_scale, 3),
                "reaction_time_s": round(self.t_r, 4), "events": list(self.events)[-10:],
                "residual": self.stats.summary()}

    # ------------------------------------------------------------------ SSM, PFL, pre-emptive stiffness
    def protective_distance(self, v_r: float, v_h: float) -> float:
        """S_p (m) for robot speed v_r and human speed v_h."""
        s = self.cfg
        b = s.stopping_distance_m * min(1.0, v_r / self.v_nom)
        return v_h * (self.t_r + s.stopping_time_s) + v_r * self.t_r + b + s.intrusion_m + \
            s.sensor_uncertainty_m + s.robot_uncertainty_m

    def _speed(self, now: float, q: FloatArray, traj: PointToPoint, attached: bool) -> None:
        s = self.cfg
        target = 1.0
        if self.reaction:
            target, self.ssm_state = 1.0, "reacting"
        elif attached and s.ssm:
            sep = self.separation
            if sep.distance_m is None:
                target, self.ssm_state, self.s_p = s.unknown_speed_scale, "unknown", math.nan
            else:
                v_h = sep.approach_mps if sep.approach_mps is not None else s.human_speed_mps
                v_h = max(0.0, v_h)
                base = self.protective_distance(0.0, v_h)
                self.s_p = base
                v_allowed = (sep.distance_m - base) / (self.t_r + s.stopping_distance_m / self.v_nom)
                target = min(1.0, max(0.0, v_allowed / self.v_nom))
                self.ssm_state = "stop" if target <= 0.0 else ("limited" if target < 1.0 else "clear")
                fast = s.ssm_carry_on_mps > 0.0 and sep.approach_mps is not None \
                    and sep.approach_mps >= s.ssm_carry_on_mps
                if fast and target < 1.0 and too_late_to_stop(sep.distance_m, v_h, self.t_r + s.stopping_time_s):
                    target, self.ssm_state = 1.0, "carry_on"
                if s.ssm_evade and target < 1.0 and self._evade(now, q, traj):
                    target = 1.0
        else:
            self.ssm_state = "off"
        if self._evade_saved is not None and self.ssm_state not in ("evade", "reacting"):
            # the body is past (or slow, or SSM clear): back to the task from where the evasion left the arm
            traj.move_to(self._evade_saved, now)
            self._evade_saved = None
        if attached and s.pfl and not self.reaction:
            target = min(target, self._pfl_scale(q))
        # falls at once, rises at a bounded rate
        if target < self.speed_scale:
            self.speed_scale = target
        else:
            self.speed_scale = min(target, self.speed_scale + s.resume_speed_rate_per_s * self.period)
        traj.set_rate(self.speed_scale, now)

    def _evade(self, now: float, q: FloatArray, traj: PointToPoint) -> bool:
        """SSM would slow or stop the arm for the nearest body: True when it moves off that body's line of
        travel instead (``ssm_state`` 'evade'), or need not stop since the task takes the arm away from it
        ('away') or the line misses it ('off_path'); False (the stop stands) for a slow or untracked body, or
        a task heading into the body's line."""
        s = self.cfg
        tr = self._tracks[0] if self._tracks else None
        if tr is None or float(np.hypot(tr.velocity[0], tr.velocity[1])) < s.evade_min_speed_mps:
            return False
        task = self._evade_saved if self._evade_saved is not None else traj.target
        p, v = np.asarray(tr.position[:2], dtype=float), np.asarray(tr.velocity[:2], dtype=float)
        lead = max(0.0, now - self._snap_stamp) + self.t_r  # the track's age, then the system's reaction
        what, dq = evasion_step(self.arm, q, p, v, lead, s.evade_clear_m, task - q, s.evade_max_rad)
        if what == "stop":
            return False
        self.ssm_state = what
        if dq is not None:
            if self._evade_saved is None:
                self._evade_saved = traj.target.copy()
                traj.set_rate(1.0, now)
                traj.move_to(self._step_within_limits(q, dq), now)
            elif traj.done(now):  # the last step ended short of clear: another from where the arm is
                traj.move_to(self._step_within_limits(q, dq), now)
        elif self._evade_saved is not None and not traj.done(now):
            self.ssm_state = "evade"  # the step runs to its end before the task takes over again
        # a protective motion or carrying on away from the body, not a resume: no ramp
        self.speed_scale = 1.0
        return True

    def _yield(self, now: float, q: FloatArray, traj: PointToPoint) -> None:
        """``safety.yield_to_bodies`` (docs/safety.md "The reference yields to a moving body"): every new
        snapshot and every YIELD_EVERY cycles, per track moving at ``yield_min_speed_mps`` or more, the body
        (its nearest point and centroid, constant velocity from the snapshot's capture) against the arm over
        ``yield_horizon_s``, the arm either going on with the task (its reference) or standing where it is (after
        T_r); the reference yields — stands where the arm is, backed off along the separation by what the body
        closes in T_r — when going on comes within S_p(0, 0) of the body and standing keeps clearly more
        clearance, and goes on with the task (a new segment from the arm) once going on clears S_p(0, 0) + Z_d
        or is no worse than standing. Contact reactions take precedence; tracks older than
        ``perception.stale_after_ms`` (vision lost) are left to the vision-lost fallback."""
        s = self.cfg
        was = self._yield_saved is not None
        on = False
        fresh = bool(self._tracks) and now - self._snap_stamp <= self._tracks_stale_s
        if s.yield_to_bodies and not self.reaction and fresh:
            self._yield_n += 1
            if self._snap_stamp != self._yield_stamp or self._yield_n >= YIELD_EVERY:
                self._yield_stamp, self._yield_n = self._snap_stamp, 0
                self._yield_body = self._yield_decide(now, q, traj, was)
            on = self._yield_body is not None
        else:
            self._yield_body = None
        if on and self._yield_body is not None:
            if not was:
                self._yield_saved = traj.target.copy()
            p, v, keep = self._yield_body
            traj.set_rate(1.0, now)
            traj.hold(self._step_within_limits(q, backoff_step(self.arm, q, p, v, self.t_r, keep)), now)
        elif was:
            target = self._yield_saved
            self._yield_saved = None
            if not self.reaction and target is not None:
                traj.hold(q, now)
                traj.move_to(target, now)
        self.yielding = on

    def _yield_decide(self, now: float, q: FloatArray, traj: PointToPoint,
                      yielding: bool) -> tuple[FloatArray, FloatArray, float] | None:
        """The body to yield to now ((its nearest point now, its velocity), world x-y, and the clearance to back
        off to) or None."""
        s = self.cfg
        taus = np.linspace(0.0, s.yield_horizon_s, YIELD_STEPS)
        if yielding and self._yield_saved is not None:  # going on = a new segment from the arm, from rest
            go_traj = PointToPoint(traj.vmax, traj.amax, q_start=q)
            go_traj.move_to(self._yield_saved, now)
            q_go = go_traj.at(now + taus)
        else:
            q_go = traj.at(now + taus)
        q_stand = q_go[np.minimum(np.arange(len(taus)), int(np.searchsorted(taus, self.t_r)))]
        need = self.protective_distance(0.0, 0.0)
        age = max(0.0, now - self._snap_stamp)
        for tr in self._tracks:
            v = np.asarray((tr.velocity if tr.body_velocity is None else tr.body_velocity)[:2], dtype=float)
            body = np.array([tr.position[:2], tr.centroid[:2]], dtype=float) + age * v
            if float(np.hypot(v[0], v[1])) < s.yield_min_speed_mps:
                # a standing body: the C-Force keeps the arm off it — unless it is already this close
                # (yield_near_standing): there the field's cells surround the arm's configuration and cancel,
                # and a held reference leaves the arm chattering at it; back off to S_p(0, 0) and stay there
                # while going on would come back within it
                if not (s.yield_near_standing and tr.age >= NEAR_STANDING_MIN_FRAMES and
                        tr.distance_m < need + s.sensor_uncertainty_m):
                    continue  # (a young track's velocity is no evidence that the body stands)
                go, _stand = yield_look_ahead(self.arm, q_go, q_stand, body, v, taus)
                if min(go, tr.distance_m) < need + (s.sensor_uncertainty_m if yielding else 0.0):
                    return body[0], v, need
                continue
            # what the body closes before the arm can react (T_r) widens the radius: a slow forearm closing on
            # the tip was met 0.15 s after the back-off began at the plain 7 cm
            lead = max(0.0, tr.approach_mps or 0.0) * self.t_r if s.yield_near_lead else 0.0
            if s.yield_near_standing and s.yield_near_moving and tr.age >= NEAR_STANDING_MIN_FRAMES and \
                    tr.distance_m < need + s.sensor_uncertainty_m + lead:
                return body[0], v, need  # a body this close, moving: back off from it whatever the task does
            go, stand = yield_look_ahead(self.arm, q_go, q_stand, body, v, taus)
            if (go < need + s.sensor_uncertainty_m and stand >= go) if yielding else \
                    (go < need and stand > go + s.sensor_uncertainty_m):
                return body[0], v, 0.0
        return None

    def _pfl_scale(self, q: FloatArray) -> float:
        """Speed scale so that the nearest link's tip moves no faster than v_rel,max (Annex A); recomputed when
        the nearest link changes or every 50 cycles (the effective mass changes with q)."""
        link = self.separation.nearest_link
        key = int(round(float(np.sum(q)) * 20.0))  # ~0.05 rad bins of the configuration
        ck, cl, cv = self._pfl_cache
        if ck == key and cl == link:
            return cv
        links = [link] if link is not None and 0 <= link < self.arm.n else list(range(self.arm.n))
        m_r = max(self.arm.effective_mass(q, k, 1.0) for k in links)
        v = pfl_max_speed(self.cfg.body_region, m_r)
        scale = min(1.0, v / self.v_nom)
        self._pfl_cache = (key, link, scale)
        return scale

    def _preempt(self) -> None:
        """P_t cap from separation and time to contact: reaction stiffness at 0 m or at preempt_ttc_s, none
        beyond preempt_distance_m and preempt_ttc_s (linear in between, the lower of the two)."""
        s = self.cfg
        sep = self.separation
        if not s.preemptive_stiffness or sep.distance_m is None or not sep.measured:
            # only a measured body separation: the nearest seen point is often the table or a wall
            self.pt_cap = math.inf
            return
        d = max(0.0, sep.distance_m - s.sensor_uncertainty_m)
        v_h = sep.approach_mps if sep.approach_mps is not None else s.human_speed_mps
        f = 1.0
        if s.preempt_distance_m > 0.0:
            f = min(f, d / s.preempt_distance_m)
        if v_h > 0.0 and s.preempt_ttc_s > 0.0:
            f = min(f, (d / v_h) / s.preempt_ttc_s)
        f = max(0.0, f)
        self.pt_cap = math.inf if f >= 1.0 else self.pt_react + f * (self.pt_max - self.pt_react)
