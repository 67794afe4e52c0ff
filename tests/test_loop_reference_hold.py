"""No creeping into a held-off body (issue 20): while F_R sits at its clamp the reference holds instead of
pulling the arm in; it resumes once the field eases. Lock-step, a C-obstacle injected as a snapshot."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from controller.config import Config
from controller.perception.cobstacle import CObstacleSnapshot, grid_axes
from controller.service.telemetry import decode, encode_state
from sim.experiments.paper import paper_config
from sim.runners.lockstep import LockstepRunner

#: a leash whose pull (Kp * leash = 18 / 9 / 3 Nm) is above the default F_R clamp (6 / 3 / 1 Nm): without the
#: hold the moving reference drags the arm into the obstacle the field tries to hold it off
LEASH = 0.3


class Source:
    """A fixed snapshot; with ``clock`` set, stamped as just captured every time it is read (a live camera):
    the yield leaves tracks older than perception.stale_after_ms to the vision-lost fallback."""

    def __init__(self) -> None:
        self.snap: CObstacleSnapshot | None = None
        self.clock: Callable[[], float] | None = None

    def latest(self) -> CObstacleSnapshot | None:
        if self.snap is None or self.clock is None:
            return self.snap
        return dataclasses.replace(self.snap, stamp=self.clock())


def wall(cfg: Config, grid: int = 32) -> CObstacleSnapshot:
    """q1 in (0.3, 0.42) for every q2, q3: between the start and the target, no way round."""
    axes = grid_axes(cfg.robot.joint_limit_rad, grid)
    occ = np.zeros((grid,) * 3, dtype=bool)
    occ[(axes[0] > 0.3) & (axes[0] < 0.42)] = True
    return CObstacleSnapshot(occ, axes, 0.0, 1)


def run(hold: bool, seconds: float = 5.0) -> dict[str, Any]:
    cfg = paper_config()  # the paper's set-up (sim/experiments/paper.py), not the shipped defaults
    cfg = replace(cfg, cforce=replace(cfg.cforce, method="rs"),
                  control=replace(cfg.control, cforce_leash_rad=LEASH, hold_on_saturation=hold))
    src = Source()
    r = LockstepRunner(cfg, record_s=seconds + 2.0, perception=src)
    svc = r.service
    reasons: list[str] = []
    r.hooks.append(lambda _t: reasons.append(svc.hold.reason))
    try:
        r.start()
        i0 = r.recorder.n
        src.snap = wall(cfg)
        svc.move_to((0.7, 0.5, 0.0))
        r.run(seconds)
        q = r.recorder.series("q")[i0:]
        doc = decode(encode_state(svc.telemetry.drain()[-1]))
        return {"q1_max": float(np.max(q[:, 0])), "reasons": set(reasons), "doc": doc,
                "f_r": r.recorder.series("f_r")[i0:], "transitions": [x[2] for x in svc.supervisor.transitions]}
    finally:
        r.close()


def test_saturated_field_holds_the_reference_instead_of_dragging_the_arm_in() -> None:
    held, dragged = run(True), run(False)
    face = 0.3  # the wall's near face (q1)
    # without the hold the reference pulls the arm closer to (or into) the wall than with it
    assert dragged["q1_max"] > held["q1_max"] + 0.01
    assert held["q1_max"] < face
    assert "saturated" in held["reasons"] and not (dragged["reasons"] - {""})
    assert any("held off by a body" in t for t in held["transitions"])
    assert held["doc"]["hold"] in ("saturated", "no_progress", None)


def _standing_body_at_the_arm(svc: Any, toward: np.ndarray) -> Any:
    """A snapshot carrying one standing body track 2 cm (clearance) from the arm's link 2, on the side the
    task's motion turns the arm to (``toward``, world x-y): the wall's C-obstacle beside it."""
    from controller.perception.cobstacle import BodyTrack
    from controller.safety.layer import arm_clearance

    arm, q = svc.arm, svc.estimator.q.copy()
    joints = arm.joint_positions(q)
    mid = 0.5 * (joints[1] + joints[2])
    link_dir = (joints[2] - joints[1]) / np.linalg.norm(joints[2] - joints[1])
    n = np.array([-link_dir[1], link_dir[0]])
    n = n if n @ toward > 0 else -n
    p = mid + (0.5 * float(arm.widths[1]) + 0.02) * n
    clear = float(arm_clearance(arm, q[None, :], p[None, None, :])[0])
    tr = BodyTrack(1, (p[0], p[1], 0.0), (0.0, 0.0, 0.0), 0.01, 0.02, (p[0], p[1], 0.0), clear, 1, 0.0, 200, 20)
    return tr, p


def test_backing_off_a_standing_body_overrides_the_reference_hold() -> None:
    """The reference hold keeps the arm where the field left it; with safety.yield_near_standing a standing
    body already within S_p(0, 0) + Z_d of the held arm makes the reference back the arm off it (to S_p(0, 0))
    instead — the arm's clearance to the body grows to S_p(0, 0); without the switch it stays closer."""
    from controller.safety.layer import arm_clearance

    out = {}
    for near in (True, False):
        cfg = paper_config()
        cfg = replace(cfg, cforce=replace(cfg.cforce, method="rs"),
                      control=replace(cfg.control, cforce_leash_rad=LEASH, hold_on_saturation=True),
                      safety=replace(cfg.safety, yield_to_bodies=True, yield_near_standing=near))
        src = Source()
        r = LockstepRunner(cfg, record_s=8.0, perception=src)
        svc = r.service
        try:
            r.start()
            src.snap = wall(cfg)
            svc.move_to((0.7, 0.5, 0.0))
            for _ in range(250):  # until the wall holds the reference off
                r.run(0.02)
                if svc.hold.reason in ("saturated", "no_progress"):
                    break
            assert svc.hold.reason in ("saturated", "no_progress"), "held off by the wall first"
            q_before = svc.estimator.q.copy()
            j = svc.arm.joint_positions(q_before)
            toward = j[3] - svc.arm.joint_positions(q_before + np.array([-0.05, 0.0, 0.0]))[3]  # +q1 motion
            tr, p = _standing_body_at_the_arm(svc, toward)
            src.snap = dataclasses.replace(wall(cfg), separation_m=tr.distance_m, nearest_link=1, bodies=1,
                                           tracks=(tr,))
            src.clock = lambda runner=r: runner.t  # a live track, not one from a camera that died
            r.run(1.5)
            q_after = svc.estimator.q.copy()
            c0 = float(arm_clearance(svc.arm, q_before[None, :], p[None, None, :])[0])
            c1 = float(arm_clearance(svc.arm, q_after[None, :], p[None, None, :])[0])
            out[near] = (c0, c1, svc.safety.status()["backing_off"])
            need = svc.safety.protective_distance(0.0, 0.0)  # S_p(0, 0) = C + Z_d + Z_r, what it backs off to
        finally:
            r.close()
    c0, c1, backing = out[True]
    assert c0 < need <= c1 + 0.005 and backing, out  # backed off to S_p(0, 0) at least
    _c0, c1_off, backing_off = out[False]
    assert not backing_off and c1 > c1_off + 0.02, out  # the field and the hold alone leave it closer
