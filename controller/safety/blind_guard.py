"""Vision lost: make a contact that still comes as harmless as the physics allows, and get out of the way
of a body that was still approaching when the camera died.

Two parts the service runs while vision is lost (``controller.safety.vision_fallback`` keeps the map):

- :class:`BlindContact` — proprioceptive contact detection at its most sensitive while blind, with a
  reaction that yields: on a contact the arm *floats* (tau = G(q) - Kd qd: gravity compensation and the
  PD's damping, no stiffness term) at the softest total pressure that still holds it against gravity
  (:func:`holding_pt`), and the protective stop's hold point follows the
  arm wherever the body pushes it; once the residual has stayed below the release level for
  ``CLEAR_S`` the arm holds again where it was pushed to. The residual comes from the safety layer's
  momentum observer when contact detection is configured, else from an observer of its own started at
  the loss. Thresholds: ``safety.contact_threshold_nm`` times ``perception.fallback_contact_scale`` — the
  configured ones are set against the model error of fast free motion, and a held arm barely moves.
- :class:`Retreat` — a body still approaching when the camera died is assumed to keep coming. The approach
  is measured in C-space, where no tracker is needed: the distance from the arm's configuration at the
  loss to the nearest occupied cell, in the last map and in one 0.1-0.3 s older (both read at the *same*
  q, so the arm's own motion does not count). If it shrank, the hold point moves away from that nearest
  cell at the rate it closed in (joint speed limits kept, direction kept), until the arm's Cartesian
  travel bound (sum rho_j |dq_j|, ``controller.perception.growth``) reaches
  ``perception.fallback_growth_max_m``, a joint comes within RETREAT_LIMIT_MARGIN_RAD of its limit, or the
  next hold point lies in the grown remembered map: a bounded retreat along the worst-case approach, where
  the grown map alone (capped at the arm) stops pushing. Tracks (``BodyTrack``) do not steer it: with no
  learned background the static/dynamic split is degraded and they follow the table (where the split is
  valid, :func:`tracker_says_approaching` decides between it and the clearing below).
- :meth:`Retreat.retract` — after a blind float the arm must not stay where the body pushed it: a body that
  dwells there is met again (the float is not neutral: the muscles' own elasticity at the float's low P_t
  pulls the arm back into it; suite seeds 10005/10006 hit again 0.5-1.3 s after the first touch at 100-250 N).
  When the float ends, the hold point moves on along the residual at the detection that started the float
  (the joint-space direction the body pushed the arm, tau_ext = J^T F: moving along it moves the contact
  point along F, away from the body; later detections in the same float can be the muscles' pull back)
  at ``RETRACT_SPEED_MPS`` (Cartesian bound), for ``perception.fallback_retract_m``, within the same
  joint-limit, travel (``fallback_growth_max_m`` over the whole loss) and remembered-map bounds; then it holds.
  From a blind contact on (for the rest of this loss of vision) the remembered map's repulsion F_R is left
  out of the torque: the contact proved the map wrong around the arm (a body is where it had none, or has
  pushed the arm into its grown region), and there F_R at its clamp (40 Nm) threw the held arm back into
  the dwelling body (seed 10005: 99.6 N second hit with it, 64.6 N first touch only without it); the
  measured push direction is what the retract follows instead.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.control.actuator import MuscleModel
from controller.control.arm_model import ArmModel
from controller.perception.arm_depth import arm_segments
from controller.perception.bodies import capsule_nearest
from controller.perception.cobstacle import CObstacleSnapshot
from controller.safety.contact import ContactDetector, ContactEvent, MomentumObserver

FloatArray = NDArray[np.float64]
#: the residual below the release level this long ends a blind float (the arm holds where it was pushed)
CLEAR_S = 0.3
#: holding_pt: margin on the pressure gravity needs, and the floor (fraction of P_t,max)
HOLD_MARGIN = 1.3
HOLD_FLOOR = 0.1
#: joints stay this far inside their limits when retreating (rad)
RETREAT_LIMIT_MARGIN_RAD = 0.05
#: the retract after a blind float: Cartesian speed bound of the hold point (sum rho_j |dq_j/dt|, m/s)
RETRACT_SPEED_MPS = 0.25
#: ... and no retract when less travel than this is left of the loss's budget (m)
RETRACT_MIN_M = 0.005
#: while retracting the hold point may lead the arm by this much per joint (rad; the hold's yield band then),
#: and it waits for the arm beyond RETRACT_WAIT of it: the PD pulls (Kp * lead) against the muscles' own
#: elasticity at low P_t, which a hold point within the 0.03 rad yield band could not (it stayed put)
RETRACT_LEAD_RAD = 0.15
RETRACT_WAIT = 0.7


def holding_pt(muscles: MuscleModel, q: FloatArray, tau: FloatArray, pt_max: float) -> FloatArray:
    """Per joint, the smallest P_t (bar) whose torque range contains ``tau`` at q, times HOLD_MARGIN, at least
    HOLD_FLOOR * pt_max and at most pt_max: the softest the arm can be and still hold tau (for P_t <= p_max
    the range is [-P_t c_ant, P_t c_ag] * R, c = force per bar)."""
    e_ag, e_ant = muscles.contractions(q)
    c_ag, c_ant = muscles.force_per_bar(e_ag), muscles.force_per_bar(e_ant)
    t = np.asarray(tau, dtype=float) / muscles.radius
    c = np.where(t >= 0.0, c_ag, c_ant)
    need = np.where(c > 1e-9, np.abs(t) / np.maximum(c, 1e-9), pt_max)
    return np.asarray(np.clip(need * HOLD_MARGIN, HOLD_FLOOR * pt_max, pt_max), dtype=float)


class BlindContact:
    """Sensitive contact detection while blind; ``floating`` says the arm must float (see module docstring)."""

    def __init__(self, arm: ArmModel, muscles: MuscleModel, damping_max_nms: Sequence[float], pt_max_bar: float,
                 gain_per_s: float, threshold_nm: Sequence[float], release_ratio: float, scale: float,
                 limit_margin_rad: float) -> None:
        self.arm, self.muscles, self.pt_max = arm, muscles, pt_max_bar
        self._damping, self._gain = tuple(damping_max_nms), gain_per_s
        self.threshold = tuple(float(x) * scale for x in threshold_nm)
        self.detector = ContactDetector(self.threshold, release_ratio, arm.limits, limit_margin_rad)
        self._own: MomentumObserver | None = None
        self.floating = False
        self.contacts = 0
        self.recent = 0  # contacts since the last reset (this loss of vision)
        self.last_t = math.nan
        self.first_t = math.nan
        self.last_event: ContactEvent | None = None
        self.push_nm: tuple[float, ...] | None = None  # the residual at the detection that started the float
        self._clear_since = math.nan

    def reset(self) -> None:
        """Vision back (or a new loss): no float, a fresh detector and observer."""
        self.floating = False
        self.recent = 0
        self._clear_since = math.nan
        self.detector.reset()
        self._own = None

    def update(self, t: float, q: FloatArray, qd: FloatArray, p_ag: FloatArray, p_ant: FloatArray,
               residual: FloatArray | None) -> bool:
        """One cycle; ``residual``: the safety layer's (None: not configured, this observer's own)."""
        if residual is None:
            if self._own is None:
                self._own = MomentumObserver(self.arm, self.muscles, self._damping, self.pt_max, self._gain)
            residual = self._own.update(t, q, qd, p_ag, p_ant)
        if bool(np.any(np.isnan(residual))):
            return self.floating
        ev = self.detector.update(t, residual, q)
        if ev is not None:
            if not self.floating:  # the detection that starts a float: the push's direction (later ones may be
                self.push_nm = ev.residual_nm  # the muscles' elastic pull back, seen as the opposite torque)
            self.floating, self.contacts, self.last_t, self.last_event = True, self.contacts + 1, t, ev
            self.recent += 1
            if self.first_t != self.first_t:
                self.first_t = t
            self._clear_since = math.nan
        elif self.floating:
            if self.detector.active:
                self._clear_since = math.nan
            elif self._clear_since != self._clear_since:
                self._clear_since = t
            elif t - self._clear_since >= CLEAR_S:
                self.floating = False
        return self.floating


#: the earlier snapshot the approach is measured against: at least this much older than the last one
APPROACH_BASELINE_S = 0.1
#: ... and at most this much (older ones are forgotten)
APPROACH_HISTORY_S = 0.3
#: a decrease of the C-space distance below this many cells is noise (one cell entering), not an approach
APPROACH_MIN_CELLS = 0.75


def cspace_distance(snap: CObstacleSnapshot, q: FloatArray) -> tuple[float, FloatArray]:
    """Distance (in cells, Euclidean over the per-axis cell sizes) from q to the nearest occupied cell's box
    in ``snap``, and the unit direction (in cell units) from that box to q; (inf, 0) when empty, (0, 0)
    inside an occupied cell."""
    idx = np.nonzero(snap.occupied)
    if idx[0].size == 0:
        return math.inf, np.zeros(snap.ndim)
    cell = snap.cell_size
    off = np.stack([(float(q[j]) - snap.axes[j][i]) / (cell[j] if cell[j] > 0 else 1.0)
                    for j, i in enumerate(idx)], axis=1)
    off = np.sign(off) * np.maximum(np.abs(off) - 0.5, 0.0)  # to the cell's box, not its centre
    d2 = np.einsum("ij,ij->i", off, off)
    k = int(np.argmin(d2))
    d = math.sqrt(float(d2[k]))
    return d, (off[k] / d if d > 1e-9 else np.zeros(snap.ndim))


def occupied_at(snap: CObstacleSnapshot, q: FloatArray) -> bool:
    """Whether the cell nearest q is occupied."""
    i = tuple(int(np.argmin(np.abs(a - float(x)))) for a, x in zip(snap.axes, q.tolist(), strict=True))
    return bool(snap.occupied[i])


@dataclass(frozen=True)
class Approach:
    """What the last frames said about the nearest remembered body, seen from the arm's configuration at the
    loss: its C-space closing rate (cells/s, the arm's own motion excluded: both maps are read at the same q)
    and the direction away from it (cell units)."""

    rate_cells_s: float
    away: tuple[float, ...]
    distance_cells: float


def measure_approach(history: Sequence[CObstacleSnapshot], q: FloatArray) -> Approach | None:
    """The approach from the newest snapshot and the oldest one at least APPROACH_BASELINE_S before it
    (within APPROACH_HISTORY_S); None when there is none, or the body did not come nearer."""
    if len(history) < 2:
        return None
    last = history[-1]
    prev = next((h for h in history if APPROACH_BASELINE_S <= last.stamp - h.stamp <= APPROACH_HISTORY_S), None)
    if prev is None or prev.occupied.shape != last.occupied.shape:
        return None
    d1, u = cspace_distance(last, q)
    d0, _ = cspace_distance(prev, q)
    # (a body that only appeared, d0 = inf, gives no rate: no retreat from a guess)
    if not (math.isfinite(d0) and math.isfinite(d1)) or d0 - d1 < APPROACH_MIN_CELLS:
        return None
    return Approach((d0 - d1) / (last.stamp - prev.stamp), tuple(float(x) for x in u), d1)


def remembered_bodies(snap: CObstacleSnapshot | None, within_m: float) -> FloatArray:
    """(k, 3) world points: the nearest point of every body the snapshot's tracker saw within ``within_m`` of
    the arm. None of them when the static/dynamic split is degraded (``scene_status``): the "bodies" tracked
    then include the table and the wall, and moving away from those is not moving away from a person."""
    if snap is None or snap.scene_status or within_m <= 0.0:
        return np.zeros((0, 3))
    pts = [tr.position for tr in snap.tracks if tr.distance_m < within_m]
    return np.asarray(pts, dtype=float).reshape(-1, 3)


#: a tracked body closing on the arm faster than this (m/s) counts as approaching (tracker noise on a standing
#: body: |approach| < 0.03 m/s in the suite's scenarios)
BODY_APPROACH_MPS = 0.1


def tracker_says_approaching(snap: CObstacleSnapshot | None, within_m: float) -> bool | None:
    """Did the last frame's tracker see a body within ``within_m`` of the arm closing on it (faster than
    BODY_APPROACH_MPS)? None when it cannot tell: no snapshot, a degraded static/dynamic split, no tracked
    body within range, or none closing but one whose approach speed is unknown (the C-space measure of
    :func:`measure_approach` decides then)."""
    if snap is None or snap.scene_status:
        return None
    near = [tr for tr in snap.tracks if tr.distance_m < within_m]
    if not near:
        return None
    if any(tr.approach_mps is not None and tr.approach_mps > BODY_APPROACH_MPS for tr in near):
        return True
    # a near track whose approach speed is unknown (a young track, its velocity still uncertain) may be closing
    return None if any(tr.approach_mps is None for tr in near) else False


def body_clearance(arm: ArmModel, q: FloatArray, bodies: FloatArray) -> tuple[float, FloatArray]:
    """The arm's surface distance at q to the nearest of ``bodies`` ((k, 3) points, z ignored: the arm moves
    in its plane), and the joint-space direction that increases the distances: sum over bodies of
    J_c^T n / max(d, 1 cm)^2 (c the arm's axis point nearest the body, n the unit vector from the body to c).
    (inf, 0) without bodies; a zero direction where it is undefined (a body on a link's axis)."""
    g = np.zeros(arm.n)
    if bodies.shape[0] == 0:
        return math.inf, g
    segs, radii = arm_segments(arm, q), arm.widths / 2.0
    d_min = math.inf
    for p in bodies:
        d, k, c = capsule_nearest(np.asarray(p, dtype=float), segs, radii)
        d_min = min(d_min, d)
        n = (c - p)[:2]
        nn = float(np.linalg.norm(n))
        if nn < 1e-9:
            continue
        s = float(np.linalg.norm(c[:2] - segs[k, 0, :2])) / float(arm.lengths[k])
        g += arm.point_jacobian(q, k, min(max(s, 0.0), 1.0)).T @ (n / nn) / max(d, 0.01) ** 2
    return d_min, g


class Retreat:
    """The hold point's bounded retreat from a body still approaching at the loss, its retract along the
    residual after a blind float, and its clearing away from the bodies last seen near it (module docstring)."""

    def __init__(self, arm: ArmModel, max_speed_radps: Sequence[float], max_travel_m: float,
                 levers: FloatArray) -> None:
        self.arm = arm
        self.vmax = np.asarray(max_speed_radps, dtype=float)[:arm.n]
        self.max_travel_m = max_travel_m
        self.levers = np.asarray(levers, dtype=float)
        self.lim = np.asarray(arm.limits, dtype=float) - RETREAT_LIMIT_MARGIN_RAD
        self.approach: Approach | None = None
        self.rate = np.zeros(arm.n)  # rad/s along the retreat direction
        self.travel_m = 0.0          # Cartesian bound of the arm's motion so far (sum rho_j |dq_j|)
        self._t = math.nan
        self.retracting = False      # the current motion is a retract after a blind float (not an approach)
        self.retracts = 0
        self.clearing = False        # the current motion clears the arm from the bodies last seen (clear())
        self.clears = 0
        self._bodies = np.zeros((0, 3))
        self._clear_to_m = 0.0
        self._bend = 0.0
        self._stop_at_m = math.inf   # this motion's end (travel_m), the loss's bound applying too

    def enter(self, now: float, history: Sequence[CObstacleSnapshot], q: FloatArray,
              measure: bool = True) -> None:
        """Vision lost at ``now``: a fresh travel budget; with ``measure``, the retreat from a body still
        approaching (:func:`measure_approach`)."""
        self.approach = a = measure_approach(history, q) if measure else None
        self._t, self.travel_m, self.retracting, self._stop_at_m = now, 0.0, False, math.inf
        self.clearing = False
        if a is not None:
            cell = history[-1].cell_size
            self.rate = self._within_limits(np.asarray(a.away, dtype=float) * cell * a.rate_cells_s)

    def _within_limits(self, rate: FloatArray) -> FloatArray:
        """``rate`` scaled down, direction kept, to within the joint speed limits."""
        m = float(np.max(np.abs(rate) / self.vmax))
        return rate / m if m > 1.0 else rate

    def retract(self, now: float, residual_nm: Sequence[float], distance_m: float) -> bool:
        """After a blind float: move the hold point along ``residual_nm`` (the direction the body pushed the
        arm) for ``distance_m`` more of Cartesian travel; False (no motion) without a direction or budget."""
        r = np.asarray(residual_nm, dtype=float)[:self.vmax.size]
        lev = float(np.sum(self.levers * np.abs(r)))
        if not (distance_m > 0.0 and lev > 1e-12 and np.all(np.isfinite(r))) or \
                self.travel_m >= self.max_travel_m - RETRACT_MIN_M:
            return False
        self.rate = self._within_limits(r * (RETRACT_SPEED_MPS / lev))  # sum rho_j |qd_j| = RETRACT_SPEED_MPS
        self.approach = Approach(0.0, tuple(float(x) for x in r / float(np.linalg.norm(r))), 0.0)
        self.retracting, self.clearing, self.retracts = True, False, self.retracts + 1
        self._stop_at_m = self.travel_m + distance_m
        self._t = now
        return True

    def clear(self, now: float, bodies: FloatArray, q: FloatArray, clear_to_m: float, bend_rad: float = 0.0) -> bool:
        """Start moving the hold point away from ``bodies`` (:func:`remembered_bodies`) until the arm is
        ``clear_to_m`` from every one of them (step() re-computes the direction at the hold point every cycle);
        False (no motion) when they are that far already, there are none, or nothing is left of the budget."""
        if bodies.shape[0] == 0 or clear_to_m <= 0.0 or self.travel_m >= self.max_travel_m - RETRACT_MIN_M:
            return False
        self._bend, self._bodies, self._clear_to_m = bend_rad, np.asarray(bodies, dtype=float), clear_to_m
        if not self._clear_rate(q):
            return False
        self.approach = Approach(0.0, tuple(float(x) for x in self.rate / float(np.linalg.norm(self.rate))), 0.0)
        self.clearing, self.retracting, self.clears = True, False, self.clears + 1
        self._stop_at_m = math.inf
        self._t = now
        return True

    def leave(self) -> None:
        self.approach = None
        self._t = math.nan
        self.retracting = self.clearing = False

    @property
    def active(self) -> bool:
        return self.approach is not None

    @property
    def leading(self) -> bool:
        """The hold point leads the arm (a retract or a clearing: RETRACT_LEAD_RAD, not the hold's yield band)."""
        return self.active and (self.retracting or self.clearing)

    def _with_bend(self, q: FloatArray, g: FloatArray, clearing: bool) -> FloatArray:
        """The clearing direction (unit Cartesian bound; zero once clear) plus, with a bend set, joints 2..n
        bent on (their own sign) until each is bent by at least that much: a straight chain pushed along its
        links has no joint that can yield."""
        lev = float(np.sum(self.levers * np.abs(g)))
        u = g / lev if clearing and lev > 1e-12 else np.zeros_like(g)
        if self._bend > 0.0:
            b = np.zeros_like(g)
            for j in range(1, g.size):
                if abs(float(q[j])) < self._bend:
                    b[j] = 1.0 if q[j] >= 0.0 else -1.0
            lb = float(np.sum(self.levers * np.abs(b)))
            if lb > 0.0:
                u = u + b / lb
        return u

    def _clear_rate(self, q_hold: FloatArray) -> bool:
        """The clearing's rate at the hold point; False when it is done (clear, or no direction left)."""
        d, g = body_clearance(self.arm, q_hold, self._bodies)
        g = self._with_bend(q_hold, g, d < self._clear_to_m)
        lev = float(np.sum(self.levers * np.abs(g)))
        if lev <= 1e-12:
            return False
        self.rate = self._within_limits(g * (RETRACT_SPEED_MPS / lev))  # sum rho_j |qd_j| = RETRACT_SPEED_MPS
        return True

    def step(self, now: float, q_hold: FloatArray, blocked: Callable[[FloatArray], bool] | None = None,
             q: FloatArray | None = None) -> FloatArray:
        """The hold point's step this cycle; ends (for good) at the travel bound, a joint limit or where
        ``blocked`` (a remembered obstacle) says the next point is occupied (and this one is not). A retract
        waits while the hold point leads the arm ``q`` by more than RETRACT_WAIT * RETRACT_LEAD_RAD."""
        dq = np.zeros(q_hold.size)
        t0, self._t = self._t, now
        if self.approach is None or t0 != t0 or now <= t0:
            return dq
        if self.leading and q is not None and \
                float(np.max(np.abs(q_hold - q))) > RETRACT_WAIT * RETRACT_LEAD_RAD:
            return dq
        if self.clearing and not self._clear_rate(q_hold):
            self.leave()
            return dq
        dq = self.rate * (now - t0)
        nxt = q_hold + dq
        travel = float(np.sum(self.levers * np.abs(dq)))
        if np.any(np.abs(nxt) > self.lim) or self.travel_m + travel > min(self.max_travel_m, self._stop_at_m) or \
                (blocked is not None and blocked(nxt) and not blocked(q_hold)):  # leaving a cell is fine
            self.leave()
            return np.zeros(q_hold.size)
        self.travel_m += travel
        return dq
