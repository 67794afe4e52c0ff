"""The loop's plug-ins: a perception snapshot source, a C-Force and a stiffness policy (lock-step)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from controller.cforce import make_cforce
from controller.config import load_config
from controller.perception.cobstacle import CObstacleSnapshot, grid_axes
from sim.experiments.paper import paper_config
from sim.runners.lockstep import LockstepRunner


class StubPerception:
    """An obstacle block in C-space around q1 = 0.3 rad (all q2, q3), stamped at t = 0."""

    def __init__(self) -> None:
        axes = grid_axes([1.0, 1.0, 1.0], 16)
        occ = np.zeros((16, 16, 16), dtype=bool)
        occ[(axes[0] > 0.45) & (axes[0] < 0.7)] = True
        self.snap = CObstacleSnapshot(occ, axes, stamp=0.0, seq=1)
        self.calls = 0

    def latest(self) -> CObstacleSnapshot | None:
        self.calls += 1
        return self.snap


@dataclass(frozen=True)
class HalfStiffness:
    pt_bar: float
    name: str = "half"

    def total_pressure(self, qd: NDArray[np.float64], f_r: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.full(3, self.pt_bar)


def test_perception_cforce_and_policy_plug_in() -> None:
    cfg = paper_config()  # the paper's field, PD and MAX (sim/experiments/paper.py)
    cfg = replace(cfg, cforce=replace(cfg.cforce, method="rs", ks=0.05, radius_rad=0.3))
    perception = StubPerception()
    r = LockstepRunner(cfg, record_s=6.0, perception=perception,
                       stiffness=HalfStiffness(cfg.pressure.pt_max_bar / 2))
    try:
        assert r.service.cforce.name != "none"  # a perception source brings the configured C-Force
        r.start()
        r.move((0.4, 0.0, 0.0), hold_s=1.0)
        rec = r.recorder
        f_r, tau, tau_c = rec.series("f_r"), rec.series("tau"), rec.series("tau_c")
        assert perception.calls > 100
        assert np.max(np.abs(f_r[:, 0])) > 0.0
        assert np.all(f_r[:, 0] <= 1e-12), "the obstacle at q1 > 0.45 pushes joint 1 back (negative)"
        assert np.allclose(tau, tau_c + f_r)
        assert np.allclose(rec.series("pt")[rec.state[: rec.n] == 3], cfg.pressure.pt_max_bar / 2)
        assert r.service.cobstacle_age > 0.0
        assert r.service.telemetry.pop() is not None
    finally:
        r.close()


def test_default_has_no_cforce_and_swaps_at_run_time() -> None:
    cfg = load_config()
    r = LockstepRunner(cfg, record_s=2.0)
    try:
        assert r.service.cforce.name == "none" and r.service.perception is None
        r.start()
        r.service.cforce = make_cforce(replace(cfg.cforce, method="rs"))  # a plain reference swap
        r.service.move_to((0.1, 0.0, 0.0))
        r.run(0.2)
        assert np.all(r.recorder.series("f_r") == 0.0)  # no snapshot: zero F_R
    finally:
        r.close()
