"""Lock-step runs on the real plant: every demo target reached, overshoot and settling reported."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from controller.config import load_config
from controller.service.supervisor import State
from sim.demo.lockstep import DEMO_TARGETS
from sim.runners.lockstep import LockstepRunner, TargetResult


@pytest.fixture(scope="module")
def demo_results() -> Iterator[tuple[LockstepRunner, list[TargetResult]]]:
    r = LockstepRunner(load_config(), record_s=30.0)
    r.start()
    results = [r.move(t, hold_s=1.0) for t in DEMO_TARGETS]
    yield r, results
    r.close()


def test_every_demo_target_reached(demo_results: tuple[LockstepRunner, list[TargetResult]]) -> None:
    r, results = demo_results
    assert r.service.supervisor.state == State.RUNNING
    for res in results:
        assert res.reached, res
        assert res.final_error_rad < 0.02
        assert res.settling_time_s is not None and math.isfinite(res.settling_time_s)
        assert 0.0 <= res.overshoot_pct < 5.0  # tuned for no big overshoot at MAX stiffness


def test_tracking_follows_reference_and_keeps_pressures_legal(
        demo_results: tuple[LockstepRunner, list[TargetResult]]) -> None:
    r, _ = demo_results
    rec = r.recorder
    running = rec.state[: rec.n] == 3
    err = np.abs(rec.series("q") - rec.series("q_ref"))[running]
    assert np.max(err) < 0.25
    for name in ("p_cmd_ag", "p_cmd_ant"):
        p = rec.series(name)
        assert np.all(p >= 0.0) and np.all(p <= r.cfg.pressure.p_max_bar + 1e-9)
    pt = rec.series("pt")[running]
    assert np.allclose(pt, r.cfg.pressure.pt_max_bar)  # MAX stiffness by default
    assert np.allclose((rec.series("p_cmd_ag") + rec.series("p_cmd_ant"))[running], pt)


def test_lower_stiffness_still_reaches_and_is_reported() -> None:
    from controller.service.commands import Command

    r = LockstepRunner(load_config(), record_s=10.0)
    try:
        r.start()
        r.service.submit(Command("stiffness", {"policy": "constant", "pct": 68.0}))
        res = r.move((0.6, -0.4, 0.3), hold_s=2.0)
        assert r.service.stiffness.name == "constant"
        assert np.allclose(r.service.pt, 0.68 * r.cfg.pressure.pt_max_bar)
        assert res.final_error_rad < 0.02
    finally:
        r.close()


def test_one_kilohertz_lockstep() -> None:
    r = LockstepRunner(load_config(), rate_hz=1000.0, record_s=5.0)
    try:
        r.start()
        res = r.move((0.4, 0.3, -0.3), hold_s=1.0)
        assert res.reached and res.final_error_rad < 0.02
    finally:
        r.close()
