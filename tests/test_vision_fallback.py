"""Vision lost (issue 20): the remembered map's growth, the guard around the arm, the hold point's yield."""

from __future__ import annotations

import itertools
import math

import numpy as np

from controller.config import load_config
from controller.control.arm_model import ArmModel
from controller.perception.cobstacle import CObstacleSnapshot, grid_axes
from controller.safety.reference_hold import ReferenceHold, SaturationWatch
from controller.safety.vision_fallback import (
    AwayGate,
    FallbackParams,
    VisionFallback,
    cspace_levers,
    dilate,
    growth_cells,
)


def _arm() -> ArmModel:
    return ArmModel.from_config(load_config().robot)


def test_levers_bound_every_point_jacobian() -> None:
    """rho_j bounds column j of the Jacobian of every point of the arm, at any configuration."""
    arm = _arm()
    rho = cspace_levers(arm)
    assert np.all(np.diff(rho) < 0)  # joint 1 moves the most arm
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.uniform(-1, 1, 3)
        for link, s in itertools.product(range(3), (0.0, 0.5, 1.0)):
            jac = arm.point_jacobian(q, link, s)
            assert np.all(np.linalg.norm(jac, axis=0) <= rho + 1e-12)


def test_growth_cells_scale_with_distance_and_lever() -> None:
    rho = np.array([0.72, 0.42, 0.17])
    cell = np.full(3, 2.0 / 24)
    assert growth_cells(0.0, rho, cell) == (0, 0, 0)
    assert growth_cells(math.nan, rho, cell) == (0, 0, 0)
    r = growth_cells(0.1, rho, cell)
    assert r == tuple(math.ceil(0.1 / (x * 2.0 / 24)) for x in rho)
    assert r[0] < r[1] < r[2]  # the shorter the lever, the more C-space a body's motion covers
    # the growth covers the distance: r_j cells of joint j sweep at least delta at lever rho_j
    assert all(k * c * x >= 0.1 - 1e-12 for k, c, x in zip(r, cell, rho, strict=True))


def test_dilate_equals_brute_force_box() -> None:
    rng = np.random.default_rng(0)
    occ = rng.random((9, 8, 7)) > 0.97
    r = (1, 2, 0)
    got = dilate(occ, r)
    want = np.zeros_like(occ)
    for i, j, k in zip(*np.nonzero(occ), strict=True):
        want[max(0, i - r[0]): i + r[0] + 1, max(0, j - r[1]): j + r[1] + 1, max(0, k - r[2]): k + r[2] + 1] = True
    assert np.array_equal(got, want)
    assert np.array_equal(dilate(occ, (0, 0, 0)), occ)


def _slab_snapshot(stamp: float = 0.0) -> CObstacleSnapshot:
    axes = grid_axes([1.0, 1.0, 1.0], 24)
    occ = np.zeros((24, 24, 24), dtype=bool)
    occ[:, :, axes[2] > 0.6] = True  # a body seen at q3 > 0.6
    return CObstacleSnapshot(occ, axes, stamp, seq=7)


def test_map_grows_with_age_up_to_the_arm_never_over_it() -> None:
    fb = VisionFallback(_arm(), FallbackParams(human_speed_mps=1.6, growth_max_m=0.5))
    base = _slab_snapshot(stamp=1.0)
    q = np.array([0.0, 0.0, 0.0])
    fb.enter(1.25, base)
    assert fb.held and fb.mode == "hold"
    s1 = fb.snapshot(1.25, q)
    assert s1 is not None and s1.stamp == base.stamp and s1.seq < 0  # the capture time stays honest
    grown1 = int(s1.occupied.sum())
    assert grown1 > int(base.occupied.sum())
    assert 0.0 < fb.growth_m <= 1.6 * 0.25 + 1e-9
    # later: grown further, but the arm's own cell box stays free (q3 = 0 is 0.6 rad from the seen body)
    s2 = fb.snapshot(3.0, q + 0.3)  # (the cap is set where vision was lost: the map does not chase the arm)
    assert s2 is not None and s2.occupied.sum() >= grown1
    centres = s2.occupied_centres()
    cell = s2.cell_size
    assert np.all(np.max(np.abs(centres - q) / cell, axis=1) >= 1.0 - 1e-9)
    assert fb.growth_m <= 0.5
    # an arm further away lets the map grow more: growth is capped by the arm, not fixed
    fb2 = VisionFallback(_arm(), FallbackParams(human_speed_mps=1.6, growth_max_m=0.5))
    fb2.enter(1.25, base)
    fb2.snapshot(3.0, np.array([0.0, 0.0, -0.9]))
    assert fb2.growth_m > fb.growth_m
    fb.leave()
    assert fb.mode == "" and fb.snapshot(3.0, q) is None


def test_growth_stops_the_clear_margin_short_of_the_arm() -> None:
    """perception.fallback_growth_clear_m: the grown map stops that much (Cartesian bound) before the arm's
    cell box, so its F_R does not shove the held arm; the rest of the growth is the same."""
    base = _slab_snapshot(stamp=0.0)
    q = np.array([0.0, 0.0, -0.9])
    full = VisionFallback(_arm(), FallbackParams(human_speed_mps=1.6, growth_max_m=0.5))
    short = VisionFallback(_arm(), FallbackParams(human_speed_mps=1.6, growth_max_m=0.5, clear_m=0.1))
    for fb in (full, short):
        fb.enter(0.1, base)
        fb.snapshot(5.0, q)  # long after: grown to its cap
    assert full.growth_m > 0.1
    assert math.isclose(short.growth_m, full.growth_m - 0.1, abs_tol=1e-9)
    a, b = full.snapshot(5.0, q), short.snapshot(5.0, q)
    assert a is not None and b is not None and int(b.occupied.sum()) < int(a.occupied.sum())
    assert not (b.occupied & ~a.occupied).any() and not (base.occupied & ~b.occupied).any()
    # a body nearer the arm than the margin: no growth at all, the map as seen
    near = VisionFallback(_arm(), FallbackParams(human_speed_mps=1.6, growth_max_m=0.5, clear_m=10.0))
    near.enter(0.1, base)
    c = near.snapshot(5.0, q)
    assert c is not None and near.growth_m == 0.0 and np.array_equal(c.occupied, base.occupied)


def test_release_serves_the_last_map_ungrown() -> None:
    fb = VisionFallback(_arm(), FallbackParams(human_speed_mps=1.6, growth_max_m=0.5))
    fb.enter(0.1, _slab_snapshot(stamp=0.0))
    q = np.array([0.0, 0.0, -0.9])
    fb.snapshot(0.1, q)
    assert fb.growth_m > 0.0
    base_cells = int(_slab_snapshot().occupied.sum())
    assert fb.release() and fb.mode == "released" and not fb.release()
    s = fb.snapshot(2.0, q)
    assert s is not None and fb.growth_m == 0.0 and int(s.occupied.sum()) == base_cells


def test_no_map_no_growth() -> None:
    fb = VisionFallback(_arm(), FallbackParams())
    fb.enter(1.0, None)
    assert fb.snapshot(2.0, np.zeros(3)) is None and math.isnan(fb.growth_m)


def test_hold_point_yields_but_never_pulls_back() -> None:
    h = ReferenceHold(3, yield_rad=0.03)
    h.engage("vision_lost", 0.0)
    q = np.array([0.1, 0.2, 0.3])
    assert np.array_equal(h.point(q), q)
    # pushed 0.1 rad on joint 1: the hold point follows to within the yield band
    p = h.point(np.array([0.2, 0.2, 0.31]))
    assert np.allclose(p, [0.17, 0.2, 0.3])
    # and does not come back when the arm returns halfway
    p = h.point(np.array([0.18, 0.2, 0.3]))
    assert np.allclose(p, [0.17, 0.2, 0.3])
    h.clear()
    assert not h.active


def test_saturation_watch_engages_and_resumes() -> None:
    w = SaturationWatch([40.0, 20.0, 8.0], no_progress_s=0.5, resume_s=0.3, progress_rad=0.01)
    assert w.engage_reason(0.0, [0.0, 0.0, 0.0], 1.0) == ""
    assert w.engage_reason(0.1, [39.5, 0.0, 0.0], 1.0) == "saturated"
    assert w.engage_reason(0.2, [5.0, 0.0, 0.0], 1.0) == ""  # acting, progress timer starts
    assert w.engage_reason(0.5, [5.0, 0.0, 0.0], 0.95) == ""  # progress
    assert w.engage_reason(0.9, [5.0, 0.0, 0.0], 0.95) == ""
    assert w.engage_reason(1.01, [5.0, 0.0, 0.0], 0.95) == "no_progress"
    assert not w.may_resume(1.1, [25.0, 0.0, 0.0])  # above half the clamp
    assert not w.may_resume(1.2, [10.0, 0.0, 0.0])
    assert not w.may_resume(1.4, [10.0, 0.0, 0.0])
    assert w.may_resume(1.51, [10.0, 0.0, 0.0])


def test_away_gate_holds_towards_and_moves_away_or_in_free_space() -> None:
    g = AwayGate(resume_s=0.3)
    f = [0.0, 0.0, -1.0]  # the remembered body pushes q3 down
    assert g.must_hold(f, [0.0, 0.0, 0.5])      # the task leads into it
    assert not g.must_hold(f, [0.5, 0.0, 0.0])  # across it: neither towards nor away
    assert not g.must_hold(f, [0.0, 0.0, -0.5])
    assert not g.must_hold([0.0, 0.0, 0.0], [1.0, 0.0, 0.0])  # nothing remembered near
    # moving on again needs F_R zero or the task leading away, without interruption, for resume_s
    assert not g.may_move(0.0, f, [0.0, 0.0, -0.5])
    assert not g.may_move(0.2, f, [0.0, 0.0, -0.5])
    assert not g.may_move(0.25, f, [0.5, 0.0, 0.0])  # across: the timer restarts
    assert not g.may_move(0.3, [0.0, 0.0, 0.0], [0.5, 0.0, 0.0])
    assert g.may_move(0.61, [0.0, 0.0, 0.0], [0.5, 0.0, 0.0])
