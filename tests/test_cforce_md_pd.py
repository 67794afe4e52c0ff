"""MD C-Force (mean-distance term) and PD C-Force (derivative over perception updates), worked by hand."""

from __future__ import annotations

import numpy as np
import pytest

from controller.cforce import make_cforce, md_term, mean_direction, mean_distance, neighbourhood, pd_term
from controller.config.cforce import CForceConfig
from controller.perception.cobstacle import CObstacleSnapshot

AX = np.round(np.arange(-10, 11) * 0.1, 12)


def cells(pts: list[tuple[float, float]], stamp: float, seq: int) -> CObstacleSnapshot:
    occ = np.zeros((AX.size, AX.size), bool)
    for x, y in pts:
        occ[int(np.argmin(np.abs(AX - x))), int(np.argmin(np.abs(AX - y)))] = True
    return CObstacleSnapshot(occ, (AX, AX), stamp=stamp, seq=seq)


def cfg(method: str, ks: float = 1.0, k: float = 1.0, **kw: object) -> CForceConfig:
    kw.setdefault("taper", False)  # the paper's field: the formulas below are untapered
    return CForceConfig(method=method, ks=ks, k=k, radius_rad=0.6, d_min_rad=1e-9, max_force_nm=(1e3,) * 3,
                        **kw)  # type: ignore[arg-type]


def test_mean_direction_is_normalised_mean_of_u() -> None:
    nb = neighbourhood(cells([(0.3, 0.0), (0.0, 0.3)], 0, 0), np.zeros(2), 0.6)
    # U = (-1, 0) and (0, -1): mean (-0.5, -0.5), normalised
    assert mean_direction(nb) == pytest.approx([-np.sqrt(0.5), -np.sqrt(0.5)])
    assert mean_distance(nb) == pytest.approx([-0.15, -0.15])  # signed q - C, averaged per axis
    both = neighbourhood(cells([(0.3, 0.0), (-0.3, 0.0)], 0, 0), np.zeros(2), 0.6)
    assert mean_direction(both) == pytest.approx([0.0, 0.0])  # surrounded: no direction, no MD term


def md_between(prev_cells: list[tuple[float, float]], cur_cells: list[tuple[float, float]], dt: float, k: float,
               approach_only: bool = False) -> np.ndarray:
    q = np.zeros(2)
    prev = neighbourhood(cells(prev_cells, 0.0, 0), q, 0.6)
    cur = neighbourhood(cells(cur_cells, dt, 1), q, 0.6)
    return md_term(mean_distance(prev), mean_distance(cur), mean_direction(cur), dt, k, approach_only)


def test_md_term_hand_case_approaching_pushes_away() -> None:
    # one cell at x = 0.3 then 0.2, 0.1 s apart, q = 0: d_M = -0.3 -> -0.2,
    # dd_M/dt = (d_M(t) - d_M(t + dt))/dt = (-0.3 - -0.2)/0.1 = -1 (x); V = U = (-1, 0); <., V> = +1
    assert md_between([(0.3, 0.0)], [(0.2, 0.0)], 0.1, k=0.5) == pytest.approx([-0.5, 0.0])
    # receding obstacle: the signed paper term pulls; approach_only drops it
    assert md_between([(0.2, 0.0)], [(0.3, 0.0)], 0.1, k=0.5) == pytest.approx([0.5, 0.0])
    assert md_between([(0.2, 0.0)], [(0.3, 0.0)], 0.1, k=0.5, approach_only=True) == pytest.approx([0.0, 0.0])
    # obstacle approaching from the other side: still pushed away (+x)
    assert md_between([(-0.3, 0.0)], [(-0.2, 0.0)], 0.1, k=0.5) == pytest.approx([0.5, 0.0])


def test_md_cforce_uses_snapshot_stamps_and_is_f_rs_for_static_obstacle() -> None:
    cf = make_cforce(cfg("md", ks=1.0, k=0.5))
    q, qd = np.zeros(2), np.zeros(2)
    cf(cells([(0.3, 0.0)], 0.0, 0), q, qd, 0.0)
    f = cf(cells([(0.2, 0.0)], 0.2, 1), q, qd, 0.25)  # dt from stamps = 0.2 s -> rate 0.5
    assert f == pytest.approx([-1 / 0.2 - 0.5 * 0.5, 0.0])
    f_static = cf(cells([(0.2, 0.0)], 0.3, 2), q, qd, 0.3)  # same cells, new stamp: no motion term
    assert f_static == pytest.approx([-5.0, 0.0])


def test_pd_term_and_cforce_hand_case() -> None:
    # F_RS(prev) = 1/0.3 (-x), F_RS(cur) = 1/0.2 (-x); K (F_cur - F_prev)/dt = 0.1 (-5 + 10/3)/0.1 = -5/3
    assert pd_term(np.array([-10 / 3, 0]), np.array([-5.0, 0]), 0.1, 0.1) == pytest.approx([-5 / 3, 0.0])
    cf = make_cforce(cfg("pd", ks=1.0, k=0.1))
    q, qd = np.zeros(2), np.zeros(2)
    cf(cells([(0.3, 0.0)], 0.0, 0), q, qd, 0.0)
    s1 = cells([(0.2, 0.0)], 0.1, 1)
    first = cf(s1, q, qd, 0.1)
    assert first == pytest.approx([-5.0 - 5 / 3, 0.0])
    # no kick between updates: same snapshot, many cycles, same value (not zero, not a spike)
    for k in range(10):
        assert cf(s1, q, qd, 0.1 + 0.001 * k) == pytest.approx(first)
    # a new snapshot with the obstacle where it was: derivative exactly zero
    assert cf(cells([(0.2, 0.0)], 0.2, 2), q, qd, 0.2) == pytest.approx([-5.0, 0.0])


def test_pd_derivative_scales_with_snapshot_interval() -> None:
    terms = []
    for dt in (0.1, 0.2):
        cf = make_cforce(cfg("pd", ks=1.0, k=0.1))
        cf(cells([(0.3, 0.0)], 0.0, 0), np.zeros(2), np.zeros(2), 0.0)
        terms.append(cf(cells([(0.2, 0.0)], dt, 1), np.zeros(2), np.zeros(2), dt)[0] + 5.0)
    assert terms[0] == pytest.approx(2 * terms[1])


def test_pd_approach_only_drops_receding_rate() -> None:
    cf = make_cforce(cfg("pd", ks=1.0, k=0.1, approach_only=True))
    cf(cells([(0.2, 0.0)], 0.0, 0), np.zeros(2), np.zeros(2), 0.0)
    assert cf(cells([(0.3, 0.0)], 0.1, 1), np.zeros(2), np.zeros(2), 0.1) == pytest.approx([-10 / 3, 0.0])


def test_history_ignores_repeated_and_older_snapshots() -> None:
    cf = make_cforce(cfg("pd", ks=1.0, k=0.1))
    a = cells([(0.3, 0.0)], 1.0, 5)
    cf(a, np.zeros(2), np.zeros(2), 1.0)
    cf(a, np.zeros(2), np.zeros(2), 1.01)
    older = cells([(0.2, 0.0)], 0.5, 6)  # stamp going backwards: no derivative against it
    assert cf(older, np.zeros(2), np.zeros(2), 1.02) == pytest.approx([-5.0, 0.0])


def test_same_update_refreshed_content_keeps_history() -> None:
    cf = make_cforce(cfg("pd", ks=1.0, k=0.1))
    cf(cells([(0.3, 0.0)], 0.0, 0), np.zeros(2), np.zeros(2), 0.0)
    cf(cells([(0.25, 0.0)], 0.1, 1), np.zeros(2), np.zeros(2), 0.1)
    # same seq/stamp, new content: the derivative is still against the update at stamp 0.0
    f = cf(cells([(0.2, 0.0)], 0.1, 1), np.zeros(2), np.zeros(2), 0.1)
    assert f == pytest.approx([-5.0 - 5 / 3, 0.0])
