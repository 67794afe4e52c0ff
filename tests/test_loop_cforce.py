"""The full loop with a C-obstacle injected as a snapshot source (lock-step, simulated plant), issue 5:
the arm keeps clear of an obstacle across its path and reaches the target; where it stalls (the paper's two
undesired equilibria) the service detects and reports it; K_S is normalised to the grid resolution."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from controller.cforce import make_cforce
from controller.config import Config
from controller.perception.cobstacle import CObstacleSnapshot, grid_axes
from controller.service.telemetry import decode, encode_state
from sim.experiments.paper import paper_config
from sim.runners.lockstep import LockstepRunner

LEASH = 0.08


class Source:
    def __init__(self, snap: CObstacleSnapshot | None = None) -> None:
        self.snap = snap

    def latest(self) -> CObstacleSnapshot | None:
        return self.snap


def ball(cfg: Config, centre: tuple[float, ...], radius: float, grid: int = 32) -> CObstacleSnapshot:
    axes = grid_axes(cfg.robot.joint_limit_rad, grid)
    g = np.meshgrid(*axes, indexing="ij")
    return CObstacleSnapshot(sum((gi - c) ** 2 for gi, c in zip(g, centre, strict=True)) <= radius ** 2, axes, 0.0, 1)


def wall(cfg: Config, grid: int = 32) -> CObstacleSnapshot:
    """q1 in (0.3, 0.42) for every q2, q3: it separates start from target, no path exists."""
    axes = grid_axes(cfg.robot.joint_limit_rad, grid)
    occ = np.zeros((grid,) * 3, dtype=bool)
    occ[(axes[0] > 0.3) & (axes[0] < 0.42)] = True
    return CObstacleSnapshot(occ, axes, 0.0, 1)


def config(leash: float = 0.0, method: str = "rs") -> Config:
    cfg = paper_config()  # the paper's set-up (sim/experiments/paper.py), not the shipped defaults
    return replace(cfg, cforce=replace(cfg.cforce, method=method),
                   control=replace(cfg.control, cforce_leash_rad=leash))


def run(cfg: Config, snap: CObstacleSnapshot, target: tuple[float, ...], start: tuple[float, ...] | None = None,
        seconds: float = 8.0) -> tuple[LockstepRunner, np.ndarray[Any, Any]]:
    """Optionally move to ``start`` with no obstacle, then show the obstacle and move to ``target``."""
    src = Source()
    r = LockstepRunner(cfg, record_s=seconds + 4.0, perception=src)
    r.start()
    if start is not None:
        r.service.move_to(start)
        r.run(2.0)
    i0 = r.recorder.n
    src.snap = snap
    r.service.move_to(target)
    r.run(seconds)
    return r, r.recorder.series("q")[i0:]


def clearance(q: np.ndarray[Any, Any], centre: tuple[float, ...], radius: float) -> float:
    return float(np.min(np.linalg.norm(q - np.asarray(centre), axis=1)) - radius)


@pytest.mark.parametrize("method", ["rs", "md"])
def test_keeps_clear_of_obstacle_across_path_and_reaches_target(method: str) -> None:
    cfg = config(method=method)
    centre, rad, target = (0.3, 0.3, 0.08), 0.1, (0.6, 0.6, 0.0)  # the straight path passes 0.08 from the centre
    r, q = run(cfg, ball(cfg, centre, rad), target)
    try:
        assert clearance(q, centre, rad) > 0.03
        assert np.max(np.abs(q[-1] - target)) < cfg.control.target_tolerance_rad
        assert np.max(np.abs(r.recorder.series("f_r"))) > 0.0 and r.service.stalled == ""
    finally:
        r.close()


def test_leash_keeps_clear_of_obstacle_centred_on_path() -> None:
    centre, rad, target = (0.3, 0.3, 0.0), 0.1, (0.6, 0.6, 0.0)
    # without the leash the moving reference drags the arm through (the attractor Kp (q_ref - q) grows,
    # F_R is clamped at cforce.max_force_nm) ...
    cfg = config()
    r, q = run(cfg, ball(cfg, centre, rad), target)
    r.close()
    assert clearance(q, centre, rad) < 0.0
    # ... with it the attractor stays within what F_R can hold: the arm is deflected round and arrives
    cfg = config(LEASH)
    r, q = run(cfg, ball(cfg, centre, rad), target)
    try:
        assert clearance(q, centre, rad) > 0.0
        assert np.max(np.abs(q[-1] - target)) < cfg.control.target_tolerance_rad
    finally:
        r.close()


def test_no_path_stall_balance_detected_reported_and_cleared() -> None:
    cfg = config(LEASH)
    r, q = run(cfg, wall(cfg), (0.7, 0.5, 0.0), start=(0.0, 0.5, 0.0), seconds=6.0)
    try:
        svc = r.service
        assert np.max(q[:, 0]) < 0.3  # never entered the wall
        assert svc.stalled == "balance"  # repulsion balances the attractor in front of the wall
        assert svc.stall_since > 0.0
        st = svc.status()["stall"]
        assert st["kind"] == "balance" and st["timeout_s"] == cfg.control.stall_timeout_s
        doc = decode(encode_state(svc.telemetry.drain()[-1]))
        assert doc["stall"] == "balance" and doc["f_r"][0] < 0.0
        svc.move_to((0.0, 0.5, 0.0))  # a new move clears it (and progress keeps it clear)
        r.run(2.0)
        assert svc.stalled == ""
    finally:
        r.close()


def test_pinned_at_joint_limit_is_the_boundary_stall() -> None:
    cfg = config(LEASH)
    centre, rad = (0.4, 0.6, 0.0), 0.45
    r, q = run(cfg, ball(cfg, centre, rad), (0.9, 0.95, 0.0), start=(0.0, 0.95, 0.0))
    try:
        assert r.service.stalled == "boundary"
        assert q[-1, 1] > cfg.robot.joint_limit_rad[1] - 0.03  # pushed against joint 2's limit
        assert clearance(q, centre, rad) > 0.0
        assert r.service.supervisor.state.value == "running"  # the hard stop holds it inside limit + margin
    finally:
        r.close()


def test_ks_normalised_to_grid_resolution() -> None:
    cfg = paper_config()  # the paper's set-up (sim/experiments/paper.py), not the shipped defaults
    c = replace(cfg.cforce, method="rs", max_force_nm=(1e3, 1e3, 1e3))
    q, qd = np.array([0.05, 0.0, 0.0]), np.zeros(3)
    forces = {}
    for g in (32, 64):
        snap = ball(cfg, (0.3, 0.0, 0.0), 0.12, grid=g)
        forces[(g, True)] = make_cforce(c, cells_per_axis=g)(snap, q, qd, 0.0)
        forces[(g, False)] = make_cforce(replace(c, normalise_cells=False), cells_per_axis=g)(snap, q, qd, 0.0)
    assert forces[(32, True)] == pytest.approx(forces[(32, False)])  # the reference grid: K_S as given
    assert forces[(64, False)][0] / forces[(32, False)][0] > 6.0  # a sum over cells: ~8x at 2x resolution
    assert forces[(64, True)][0] == pytest.approx(forces[(32, True)][0], rel=0.15)
    assert forces[(32, True)][0] < 0.0
