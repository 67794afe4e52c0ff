"""F_RS against cases worked by hand from the paper's formula F_RS = K_S sum 1/d(C_i, q) U_i."""

from __future__ import annotations

import numpy as np
import pytest

from controller.cforce import make_cforce, make_distance, neighbourhood, repulsive_static
from controller.config.cforce import CForceConfig
from controller.perception.cobstacle import CObstacleSnapshot, grid_axes

AX = np.round(np.arange(-10, 11) * 0.1, 12)  # cell centres -1.0 .. 1.0 step 0.1, includes 0


def snap_with(cells: list[tuple[float, ...]], ndim: int = 2, stamp: float = 0.0, seq: int = 0) -> CObstacleSnapshot:
    axes = tuple(AX for _ in range(ndim))
    occ = np.zeros((AX.size,) * ndim, dtype=bool)
    for c in cells:
        occ[tuple(int(np.argmin(np.abs(AX - v))) for v in c)] = True
    return CObstacleSnapshot(occ, axes, stamp=stamp, seq=seq)


LIN = make_distance("linear", d_min=1e-9)


def test_single_cell_direction_and_magnitude() -> None:
    # cell at (0,0), q = (0.3, 0.4): ||q-C|| = 0.5, U = (0.6, 0.8), F = K_S/0.5 U
    f = repulsive_static(snap_with([(0.0, 0.0)]), np.array([0.3, 0.4]), ks=0.1, radius=1.0, d=LIN)
    assert f == pytest.approx([0.2 * 0.6, 0.2 * 0.8])
    # points away from the obstacle: <F, q - C> > 0
    assert float(f @ np.array([0.3, 0.4])) > 0


@pytest.mark.parametrize(("kind", "shift", "expected_d"), [
    ("linear", 0.0, 0.5), ("quadratic", 0.0, 0.25), ("shifted", 0.1, 0.4)])
def test_distance_functions(kind: str, shift: float, expected_d: float) -> None:
    d = make_distance(kind, shift=shift, d_min=1e-9)
    f = repulsive_static(snap_with([(0.0, 0.0)]), np.array([0.3, 0.4]), ks=1.0, radius=1.0, d=d)
    assert np.linalg.norm(f) == pytest.approx(1.0 / expected_d)


def test_shifted_grows_without_bound_near_inflated_boundary_then_floors() -> None:
    d = make_distance("shifted", shift=0.25, d_min=0.01)
    s = snap_with([(0.0, 0.0)])
    far = np.linalg.norm(repulsive_static(s, np.array([0.5, 0.0]), 1.0, 1.0, d))
    near = np.linalg.norm(repulsive_static(s, np.array([0.3, 0.0]), 1.0, 1.0, d))
    inside = np.linalg.norm(repulsive_static(s, np.array([0.2, 0.0]), 1.0, 1.0, d))
    assert far == pytest.approx(4.0) and near == pytest.approx(20.0) and inside == pytest.approx(100.0)


def test_radius_cut_off_is_inclusive_and_sharp() -> None:
    s = snap_with([(0.0, 0.0)])
    q = np.array([0.3, 0.4])
    assert np.all(repulsive_static(s, q, 1.0, 0.499, LIN) == 0.0)
    assert np.linalg.norm(repulsive_static(s, q, 1.0, 0.5, LIN)) == pytest.approx(2.0)


def test_symmetric_cells_cancel_across_and_add_along() -> None:
    # cells at (0.2, 0.1) and (0.2, -0.1), q at origin: y parts cancel, x parts add (both push -x)
    f = repulsive_static(snap_with([(0.2, 0.1), (0.2, -0.1)]), np.zeros(2), 1.0, 1.0, LIN)
    r = np.hypot(0.2, 0.1)
    assert f[1] == pytest.approx(0.0, abs=1e-12)
    assert f[0] == pytest.approx(-2 * (1 / r) * (0.2 / r))


def test_cell_at_q_is_skipped_and_d_min_bounds_force() -> None:
    s = snap_with([(0.0, 0.0), (0.1, 0.0)])
    f = repulsive_static(s, np.zeros(2), 1.0, 1.0, LIN)  # the cell at q has no direction
    assert f == pytest.approx([-10.0, 0.0])
    d = make_distance("linear", d_min=0.05)
    assert repulsive_static(snap_with([(0.0, 0.0)]), np.array([0.01, 0.0]), 1.0, 1.0, d) == pytest.approx([20.0, 0])


@pytest.mark.parametrize("ndim", [2, 3])
def test_window_equals_brute_force_over_all_cells(ndim: int) -> None:
    rng = np.random.default_rng(ndim)
    axes = grid_axes([1.0] * ndim, 24)
    occ = rng.random((24,) * ndim) < 0.2
    s = CObstacleSnapshot(occ, axes, 0.0)
    for _ in range(5):
        q = rng.uniform(-1, 1, ndim)
        c = s.occupied_centres()
        off = q - c
        r = np.linalg.norm(off, axis=1)
        keep = (r <= 0.4) & (r > 0)
        brute = ((0.3 / r[keep] ** 2)[:, None] * off[keep]).sum(axis=0)
        assert repulsive_static(s, q, 0.3, 0.4, LIN) == pytest.approx(brute, rel=1e-9, abs=1e-12)
        assert neighbourhood(s, q, 0.4).count == int(keep.sum())


def test_factory_clamps_per_joint_and_handles_missing_snapshot() -> None:
    cfg = CForceConfig(method="rs", ks=1.0, radius_rad=1.0, max_force_nm=(1.0, 0.5, 0.2), d_min_rad=1e-9)
    cf = make_cforce(cfg)
    s3 = snap_with([(0.0, 0.0, 0.0)], ndim=3)
    f = cf(s3, np.array([0.1, 0.1, 0.1]), np.zeros(3), 0.0)  # unclamped about 19.2 per joint
    assert f == pytest.approx([1.0, 0.5, 0.2])
    assert np.all(cf(None, np.zeros(3), np.zeros(3), 0.0) == 0.0)
    assert np.all(cf(snap_with([], ndim=3), np.full(3, 0.1), np.zeros(3), 0.0) == 0.0)
    # a 2-D C-space uses the first two limits
    assert make_cforce(cfg)(snap_with([(0.0, 0.0)]), np.array([0.1, 0.1]), np.zeros(2), 0.0) == pytest.approx(
        [1.0, 0.5])


@pytest.mark.parametrize("method", ["none", "rs", "cog", "rel", "md", "pd"])
def test_every_method_has_the_same_interface(method: str) -> None:
    cf = make_cforce(CForceConfig(method=method))
    assert cf.name == method
    s = snap_with([(0.0, 0.0)])
    cf.prepare(s)
    f = cf(s, np.array([0.1, 0.0]), np.zeros(2), 0.0)
    assert f.shape == (2,)
    assert (f[0] > 0) == (method != "none")  # every real method pushes away from the obstacle
    cf.reset()
    assert np.all(cf(None, np.zeros(2), np.zeros(2), 0.0) == 0.0)
