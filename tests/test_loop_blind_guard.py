"""Vision lost (issue 20), in the loop: a body still approaching makes the held arm retreat (bounded), a body
standing near it makes it clear away (bounded), and a contact while blind floats the arm at the softest
pressure that holds it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from controller.config import Config, load_config
from controller.control.arm_model import ArmModel
from controller.perception.cobstacle import BodyTrack, CObstacleSnapshot, grid_axes
from controller.perception.vision import StaleAfter
from controller.safety.blind_guard import body_clearance
from sim.runners.lockstep import LockstepRunner

N = 16


class ApproachingSlab:
    """Occupied where q3 > top(t): the slab comes down q3 at ``speed`` rad/s from ``top0`` while ``on``."""

    def __init__(self, top0: float, speed: float, period: float = 1 / 30) -> None:
        self.axes = grid_axes([1.0, 1.0, 1.0], N)
        self.top0, self.speed, self.period = top0, speed, period
        self.on, self.seq, self.next = True, 0, 0.0
        self.t_start = 0.0
        self.snap: CObstacleSnapshot | None = None

    def hook(self, now: float) -> None:
        if self.on and now >= self.next:
            self.seq += 1
            top = self.top0 - self.speed * max(0.0, now - self.t_start)
            occ = np.zeros((N, N, N), dtype=bool)
            occ[:, :, self.axes[2] > top] = True
            self.snap = CObstacleSnapshot(occ, self.axes, stamp=now, seq=self.seq,
                                          stats={"occupied_cells": float(occ.sum()), "occluded_cells": 0.0})
            self.next = now + self.period

    def latest(self) -> CObstacleSnapshot | None:
        return self.snap


def _cfg(**perception: object) -> Config:
    cfg = load_config()
    cfg = replace(cfg, cforce=replace(cfg.cforce, method="rs", ks=0.05, radius_rad=0.35),
                  perception=replace(cfg.perception, **perception))  # type: ignore[arg-type]
    return cfg


def _approach(retreat: bool) -> tuple[np.ndarray, np.ndarray, float, dict[str, object]]:
    """The slab comes down q3 while the arm holds q = 0; the camera dies while it still comes."""
    cfg = _cfg(fallback_retreat=retreat)
    cam = ApproachingSlab(top0=0.95, speed=0.6)
    r = LockstepRunner(cfg, record_s=6.0, perception=StaleAfter(cam, cfg.perception.stale_after_ms * 1e-3))
    svc = r.service
    qs: list[np.ndarray] = []
    r.hooks.append(cam.hook)
    r.hooks.append(lambda _t: qs.append(svc.estimator.q.copy()))
    try:
        r.start()
        svc.move_to(np.zeros(3))
        r.run(0.5)
        cam.t_start = r.t
        r.run(0.5)  # the slab's edge: 0.95 -> 0.65
        q_kill = svc.estimator.q.copy()
        cam.on = False
        r.run(2.0)
        status = svc.status()["vision"]
    finally:
        r.close()
    return q_kill, np.array(qs), float(cam.top0 - cam.speed * 0.5), status


def test_a_body_still_approaching_when_the_camera_dies_is_retreated_from() -> None:
    q_kill, qs_on, edge, st = _approach(True)
    _q, qs_off, _e, _st = _approach(False)
    end_on, end_off = qs_on[-1], qs_off[-1]
    # both hold q1, q2; with the retreat q3 goes on away from the slab (down), without it it stays put
    assert np.max(np.abs(end_on[:2] - q_kill[:2])) < 0.1
    assert end_on[2] < end_off[2] - 0.1, (end_on, end_off)
    assert end_on[2] > -1.0 + 0.04  # short of the joint limit
    # bounded: the Cartesian travel bound (sum rho_j |dq_j| <= fallback_growth_max_m), so not to the limit here
    assert st["fallback"] == "hold"
    assert end_off[2] < edge  # (sanity: the arm was clear of the slab when it died)


def test_a_contact_while_blind_floats_the_arm_soft_and_it_holds_where_pushed() -> None:
    cfg = _cfg()
    cam = ApproachingSlab(top0=2.0, speed=0.0)  # nothing near: empty map
    r = LockstepRunner(cfg, record_s=6.0, perception=StaleAfter(cam, cfg.perception.stale_after_ms * 1e-3))
    svc = r.service
    log: list[tuple[float, bool, float, np.ndarray]] = []
    r.hooks.append(cam.hook)
    r.hooks.append(lambda t: log.append((t, bool(svc.blind_contact and svc.blind_contact.floating),
                                         float(np.max(svc.pt)), svc.estimator.q.copy())))
    fb_pt = cfg.perception.fallback_stiffness_pct * cfg.pressure.pt_max_bar / 100.0
    try:
        r.start()
        svc.move_to(np.zeros(3))
        r.run(1.0)
        cam.on = False
        r.run(0.6)
        assert svc.vision_stale and svc.hold.reason == "vision_lost"
        assert svc.blind_contact is not None and svc.blind_contact.contacts == 0  # no false detection when held
        t_push = r.t
        r.plant.set_external_torque([0.0, 0.0, 0.3])  # a body pushes link 3
        r.run(0.4)
        pushed = [x for x in log if x[0] > t_push]
        assert any(f for _t, f, _p, _q in pushed)
        soft = [p for _t, f, p, _q in pushed if f]
        assert max(soft) < 0.5 * fb_pt  # softer than the held arm's P_t
        q_pushed = svc.estimator.q.copy()
        assert q_pushed[2] > 0.3  # it yielded to the push
        r.plant.set_external_torque([0.0, 0.0, 0.0])
        t_free = r.t
        r.run(1.0)
        assert not svc.blind_contact.floating and svc.hold.reason == "vision_lost"  # held again, not moving on
        after = np.array([q for t, _f, _p, q in log if t > t_free + 0.5])
        # near where it was pushed, not pulled back to where it was (q3 = 0): the muscles' own elasticity at the
        # float's low P_t brings it part of the way (measured: pushed to 0.60, held at 0.29-0.48 rad)
        assert np.min(after[:, 2]) > 0.4 * q_pushed[2]
        # ... and since the float ended, the hold point retracted on along the push (the way the body pushed
        # it: +q3), so a body dwelling where it pushed from is not met again
        assert svc.retreat is not None and svc.retreat.retracts >= 1
        assert np.median(after[:, 2]) > q_pushed[2] and svc.hold.q[2] > q_pushed[2] + 0.1
        assert svc.hold.q[2] <= svc.arm.limits[2] - 0.05 + 1e-9
        assert svc.retreat.travel_m <= cfg.perception.fallback_retract_m + 1e-9
    finally:
        r.close()


class StillBody:
    """A body standing beside the arm: the tracker's view of it (one track, not approaching; a valid static
    split) and an empty C-space map (it is beyond the C-Force's reach)."""

    def __init__(self, point: tuple[float, float, float], distance_m: float, period: float = 1 / 30) -> None:
        self.axes = grid_axes([1.0, 1.0, 1.0], N)
        self.on, self.seq, self.next, self.period = True, 0, 0.0, period
        self.track = BodyTrack(1, point, (0.0, 0.0, 0.0), 0.01, 0.05, point, distance_m, 2, 0.0, 200, 30)
        self.snap: CObstacleSnapshot | None = None

    def hook(self, now: float) -> None:
        if self.on and now >= self.next:
            self.seq += 1
            occ = np.zeros((N, N, N), dtype=bool)
            self.snap = CObstacleSnapshot(occ, self.axes, stamp=now, seq=self.seq, tracks=(self.track,),
                                          separation_m=self.track.distance_m, bodies=1,
                                          stats={"occupied_cells": 0.0, "occluded_cells": 0.0})
            self.next = now + self.period

    def latest(self) -> CObstacleSnapshot | None:
        return self.snap


def _still(clear_m: float) -> tuple[float, float, dict[str, object]]:
    """The arm holds q = (0.2, 0.1, 0.05), a body stands 12 cm right of its tip; the camera dies. The arm's
    distance to the body at the kill and 2 s later."""
    cfg = _cfg(fallback_clear_m=clear_m)
    arm = ArmModel.from_config(cfg.robot)
    q0 = np.array([0.2, 0.1, 0.05])
    tip = arm.joint_positions(q0)[-1]
    body = (float(tip[0]) + 0.12, float(tip[1]) + 0.02, 0.0)
    cam = StillBody(body, 0.1)
    r = LockstepRunner(cfg, record_s=6.0, perception=StaleAfter(cam, cfg.perception.stale_after_ms * 1e-3))
    svc = r.service
    pts = np.asarray([body])
    r.hooks.append(cam.hook)
    try:
        r.start()
        svc.move_to(q0)
        r.run(2.0)
        d_kill = body_clearance(arm, svc.estimator.q, pts)[0]
        cam.on = False
        r.run(2.0)
        d_end = body_clearance(arm, svc.estimator.q, pts)[0]
        status = svc.status()["vision"]
    finally:
        r.close()
    return d_kill, d_end, status


def test_a_body_standing_near_the_arm_when_the_camera_dies_is_cleared_from() -> None:
    """Not approaching (no rate for the retreat), it would stay where the arm holds: with fallback_clear_m the
    held arm moves away from where the tracker last saw it; without, it holds."""
    d_kill, d_end, st = _still(0.3)
    d0_kill, d0_end, _st = _still(0.0)
    assert abs(d0_end - d0_kill) < 0.01, "without the clearing the arm holds"
    assert d_end > d_kill + 0.1, (d_kill, d_end)
    assert d_end < 0.3 + 0.03, "and stops once it is the distance asked away (the arm lags its hold point)"
    assert st["fallback_contacts"] == 0
