"""Clusters, COG tracking and the eq. 3 / eq. 4 terms, against hand-worked cases."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

import controller.cforce.moving as moving
from controller.cforce import analyse, cluster_term, label_components, make_cforce
from controller.cforce.clusters import cluster_cogs
from controller.config.cforce import CForceConfig
from controller.perception.cobstacle import CObstacleSnapshot

AX = np.round(np.arange(-10, 11) * 0.1, 12)


def bfs_labels(occ: np.ndarray) -> int:
    seen = np.zeros(occ.shape, bool)
    n = 0
    for idx in zip(*np.nonzero(occ), strict=True):
        if seen[idx]:
            continue
        n += 1
        seen[idx] = True
        todo = deque([idx])
        while todo:
            c = todo.popleft()
            for ax in range(occ.ndim):
                for s in (-1, 1):
                    nb = list(c)
                    nb[ax] += s
                    t = tuple(nb)
                    if 0 <= t[ax] < occ.shape[ax] and occ[t] and not seen[t]:
                        seen[t] = True
                        todo.append(t)
    return n


@pytest.mark.parametrize("shape", [(30,), (15, 17), (9, 10, 11), (5, 6, 7, 4)])
def test_labeller_matches_face_connected_bfs(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(len(shape))
    for _ in range(4):
        occ = rng.random(shape) < 0.35
        lab, n = label_components(occ)
        assert n == bfs_labels(occ)
        assert np.all((lab > 0) == occ)
        # one label per component: (our label, component) pairs are a bijection
        assert len(set(lab[occ].tolist())) == n


def test_diagonal_cells_are_separate_clusters() -> None:
    occ = np.zeros((4, 4, 4), bool)
    occ[0, 0, 0] = occ[1, 1, 1] = True
    occ[3, 3, 2] = occ[3, 3, 3] = True  # face neighbours across the last axis
    occ[2, 0, 0] = occ[2, 0, 1] = occ[3, 0, 1] = True  # L across a leading axis
    assert label_components(occ)[1] == 4


def block(x0: int, x1: int, y0: int, y1: int, stamp: float, seq: int) -> CObstacleSnapshot:
    occ = np.zeros((AX.size, AX.size), bool)
    occ[x0:x1, y0:y1] = True
    return CObstacleSnapshot(occ, (AX, AX), stamp=stamp, seq=seq)


def test_cog_and_velocity_from_snapshot_stamps() -> None:
    a = block(14, 16, 9, 12, stamp=1.0, seq=1)  # x in {0.4, 0.5}, y in {-0.1, 0, 0.1}
    lab, n = label_components(a.occupied)
    assert np.allclose(cluster_cogs(lab, n, a.axes), [[0.45, 0.0]])
    first = analyse(a, None, gate=0.5)
    assert np.allclose(first.velocity, [[0.0, 0.0]])  # first sight: no velocity
    b = block(12, 14, 9, 12, stamp=1.1, seq=2)  # moved two cells (-0.2) in x within 0.1 s, overlapping no cell
    second = analyse(b, first, gate=0.5)
    assert np.allclose(second.velocity, [[-2.0, 0.0]])
    far = analyse(block(0, 2, 0, 2, stamp=1.2, seq=3), second, gate=0.5)  # jump beyond the gate: a new cluster
    assert np.allclose(far.velocity, [[0.0, 0.0]])


def test_overlap_wins_over_nearest_cog() -> None:
    prev = analyse(CObstacleSnapshot(_two_blobs(0), (AX, AX), 0.0, 0), None, gate=5.0)
    cur = analyse(CObstacleSnapshot(_two_blobs(1), (AX, AX), 0.1, 1), prev, gate=5.0)
    assert cur.count == 2
    assert np.allclose(cur.velocity, [[1.0, 0.0], [1.0, 0.0]])


def _two_blobs(shift: int) -> np.ndarray:
    occ = np.zeros((AX.size, AX.size), bool)
    occ[2 + shift:5 + shift, 2:4] = True
    occ[2 + shift:5 + shift, 15:17] = True
    return occ


def test_eq3_sign_approaching_cluster_pushes_q_away() -> None:
    # q at origin, COG B = (0.3, 0): I = (q - B)/|q - B| = (-1, 0). Cluster approaching: V = (-1, 0)
    # |V| cos(theta) = <V, I> = 1 > 0, term = K * 1 * I = (-K, 0): q pushed to -x, away from the cluster.
    q, cog = np.zeros(2), np.array([[0.3, 0.0]])
    assert cluster_term(q, None, cog, np.array([[-1.0, 0.0]]), k=0.5) == pytest.approx([-0.5, 0.0])
    # receding (V = +1 x): the paper's signed term pulls; approach_only drops it
    assert cluster_term(q, None, cog, np.array([[1.0, 0.0]]), k=0.5) == pytest.approx([0.5, 0.0])
    assert cluster_term(q, None, cog, np.array([[1.0, 0.0]]), k=0.5, approach_only=True) == pytest.approx([0, 0])
    # moving across the line (theta = 90 deg): no contribution
    assert cluster_term(q, None, cog, np.array([[0.0, 2.0]]), k=0.5) == pytest.approx([0.0, 0.0])


def test_eq4_manipulator_moving_towards_cluster_adds_repulsion() -> None:
    # as above plus qd = (0.5, 0) towards B: |qd| cos(phi) = <qd, I> = -0.5, V_REL = 1 - (-0.5) = 1.5
    q, cog, v = np.zeros(2), np.array([[0.3, 0.0]]), np.array([[-1.0, 0.0]])
    assert cluster_term(q, np.array([0.5, 0.0]), cog, v, k=1.0) == pytest.approx([-1.5, 0.0])
    # static cluster, q moving away: V_REL = 0 - (+0.5) < 0, a pull (the paper's sign)
    assert cluster_term(q, np.array([-0.5, 0.0]), cog, np.zeros((1, 2)), k=1.0) == pytest.approx([0.5, 0.0])


@pytest.mark.parametrize("method", ["cog", "rel"])
def test_cluster_cforce_end_to_end_and_once_per_snapshot(method: str, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[int] = []
    real = moving.analyse

    def counted(s: CObstacleSnapshot, p: object, g: float) -> object:
        calls.append(s.seq)
        return real(s, p, g)  # type: ignore[arg-type]

    monkeypatch.setattr(moving, "analyse", counted)
    cfg = CForceConfig(method=method, ks=0.0, k=2.0, radius_rad=0.6, max_force_nm=(100.0,) * 3)
    cf = make_cforce(cfg)
    q, qd = np.zeros(2), np.array([0.2, 0.0])
    a, b = block(14, 16, 9, 12, 0.0, 1), block(13, 15, 9, 12, 0.1, 2)  # COG 0.45 -> 0.35, V = -1 x
    cf(a, q, qd, 0.0)
    for _ in range(5):
        f = cf(b, q, qd, 0.1)
    assert calls == [1, 2]
    closing = 1.0 + (0.2 if method == "rel" else 0.0)
    assert f == pytest.approx([-2.0 * closing, 0.0])
