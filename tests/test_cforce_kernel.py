"""The compiled per-cycle scan agrees with the numpy reference in every dimension and distance function."""

from __future__ import annotations

import numpy as np
import pytest

from controller.cforce import Grid, label_components, local_stats, make_distance, neighbourhood
from controller.cforce.static import f_rs_from
from controller.perception.cobstacle import CObstacleSnapshot, grid_axes


@pytest.mark.parametrize("ndim", [1, 2, 3, 4])
@pytest.mark.parametrize("kind", ["linear", "quadratic", "shifted"])
@pytest.mark.parametrize("taper", [False, True])
def test_kernel_matches_numpy_reference(ndim: int, kind: str, taper: bool) -> None:
    rng = np.random.default_rng(ndim * 7 + len(kind))
    cells = {1: 40, 2: 30, 3: 16, 4: 8}[ndim]
    axes = grid_axes([1.0] * ndim, cells)
    occ = rng.random((cells,) * ndim) < 0.25
    s = CObstacleSnapshot(occ, axes, 0.0)
    d = make_distance(kind, shift=0.05, d_min=0.02, taper=taper)
    labels, n = label_components(occ)
    g = Grid.of(s)
    for q in [rng.uniform(-1.1, 1.1, ndim) for _ in range(6)] + [np.array([a[3] for a in axes])]:
        nb = neighbourhood(s, q, 0.45)
        st = local_stats(g, q, 0.45, 0.7, d, labels.reshape(-1).astype(np.int32), n)
        assert st.n_cells == nb.count
        assert st.f_rs == pytest.approx(f_rs_from(nb, 0.7, d, 0.45), rel=1e-9, abs=1e-12)
        assert st.sum_offsets == pytest.approx(nb.offsets.sum(axis=0), abs=1e-9)
        assert st.sum_directions == pytest.approx(nb.directions.sum(axis=0), abs=1e-9)
        assert set(np.nonzero(st.hits)[0].tolist()) == set(np.unique(labels[nb.index]).tolist())


def test_kernel_outside_grid_and_empty() -> None:
    axes = grid_axes([1.0, 1.0], 10)
    s = CObstacleSnapshot(np.ones((10, 10), bool), axes, 0.0)
    st = local_stats(Grid.of(s), np.array([3.0, 0.0]), 0.5, 1.0, make_distance("linear"))
    assert st.n_cells == 0 and np.all(st.f_rs == 0.0)
    with pytest.raises(ValueError, match="3 joints"):
        local_stats(Grid.of(s), np.zeros(3), 0.5, 1.0, make_distance("linear"))


def test_taper_makes_f_rs_continuous_at_the_radius() -> None:
    """A cell just inside the radius: the plain sum jumps to K_S/R there, the tapered one starts at ~0."""
    axes = grid_axes([1.0, 1.0], 41)
    occ = np.zeros((41, 41), dtype=bool)
    occ[20, 20] = True  # the cell at (0, 0)
    g = Grid.of(CObstacleSnapshot(occ, axes, 0.0))
    r = 0.3
    for taper, lo, hi in ((False, 0.99 / r, 1.01 / r), (True, 0.0, 1e-3)):
        d = make_distance("linear", taper=taper)
        inside = np.linalg.norm(local_stats(g, np.array([r - 1e-3, 0.0]), r, 1.0, d).f_rs)
        outside = np.linalg.norm(local_stats(g, np.array([r + 1e-3, 0.0]), r, 1.0, d).f_rs)
        assert outside == 0.0 and lo <= inside <= hi, (taper, inside)
    near = local_stats(g, np.array([0.1, 0.0]), r, 1.0, make_distance("linear", taper=True)).f_rs
    assert near[0] == pytest.approx((1.0 / 0.1) * (1.0 - 0.1 / r) ** 2)  # still repulsive (+x) inside
