"""The vision-lost map grown ahead on its own thread is the map the loop would have grown, to the bit."""

from __future__ import annotations

import numpy as np

from controller.config import Config
from controller.control.arm_model import ArmModel
from controller.perception.cobstacle import CObstacleSnapshot
from controller.safety.fallback_grower import FallbackGrower
from controller.safety.vision_fallback import FallbackParams, VisionFallback


def _base(g: int = 32) -> CObstacleSnapshot:
    axes = tuple(np.linspace(-1.5, 1.5, g) for _ in range(3))
    occ = np.zeros((g, g, g), dtype=bool)
    occ[20:26, 4:10, 12:18] = True  # a body well away from the arm's configuration below
    return CObstacleSnapshot(occ, axes, stamp=0.0, seq=7)


def test_grown_ahead_maps_equal_the_loops_own_and_come_from_the_thread() -> None:
    arm = ArmModel.from_config(Config().robot)
    params = FallbackParams(human_speed_mps=1.6, growth_max_m=0.5)
    plain, ahead = VisionFallback(arm, params), VisionFallback(arm, params)
    prepared: list[CObstacleSnapshot] = []
    ahead.grower = FallbackGrower(prepare=prepared.append)
    base, q = _base(), np.array([-1.0, 1.0, -1.0])
    plain.enter(0.2, base)
    ahead.enter(0.2, base)
    changes = 0
    try:
        for k in range(400):  # 0.4 s at 1 kHz after the loss
            now = 0.2 + k * 1e-3
            a, b = plain.snapshot(now, q), ahead.snapshot(now, q)
            assert a is not None and b is not None
            np.testing.assert_array_equal(a.occupied, b.occupied)
            assert plain.growth_cells == ahead.growth_cells
            assert a.stats["fallback_growth_m"] == b.stats["fallback_growth_m"]
            assert b.seq < 0 and b.stamp == base.stamp
            changes += plain.grown_here
            plain.grown_here = 0
            assert ahead.grower.wait_idle(2.0)
    finally:
        ahead.grower.stop()
    assert changes >= 4  # the growth went through several cell counts
    assert ahead.grown_here == 1  # only the first map, at the loss; every later one was grown ahead
    assert ahead.grower.built >= changes - 1 and prepared  # and prepared on the grower's thread


def test_a_new_loss_forgets_the_maps_grown_for_the_old_one() -> None:
    arm = ArmModel.from_config(Config().robot)
    fb = VisionFallback(arm, FallbackParams())
    fb.grower = FallbackGrower()
    q = np.array([-1.0, 1.0, -1.0])
    try:
        first = _base()
        fb.enter(0.2, first)
        for k in range(100):
            fb.snapshot(0.2 + k * 1e-3, q)
            fb.grower.wait_idle(2.0)
        fb.leave()
        second = _base()
        fb.enter(1.0, second)
        s = fb.snapshot(1.0, q)
        assert s is not None and fb.grown_here == 2  # grown here again: nothing of the first map is served
        assert fb.grower.ready(first, fb.growth_cells) is None
    finally:
        fb.grower.stop()
