"""No creeping into a held-off body (issue 20): while F_R sits at its clamp the reference holds instead of
pulling the arm in; it resumes once the field eases. Lock-step, a C-obstacle injected as a snapshot."""

from __future__ import annotations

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
    def __init__(self) -> None:
        self.snap: CObstacleSnapshot | None = None

    def latest(self) -> CObstacleSnapshot | None:
        return self.snap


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
