"""C-obstacle clusters (paper §III-A): connected components, their COGs B_i, tracked across snapshots.

Labelling is a compiled union-find over the flat grid with face connectivity (4-connected in 2-D,
6-connected in 3-D), any dimension, no scipy; it also sums each cluster's cell centres for its COG in the same
pass. Done once per snapshot (~0.3 ms at 32^3, ~2 ms at 64^3 here; benchmarks/cforce.json).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from controller.perception.cobstacle import CObstacleSnapshot

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int32]


@njit(cache=True, nogil=True, inline="always")
def _root(parent: NDArray[np.int64], a: int) -> int:
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True, nogil=True)
def _label(occ: NDArray[np.bool_], shape: NDArray[np.int64], axes2d: FloatArray
           ) -> tuple[NDArray[np.int32], int, FloatArray]:
    """Flat labels 1..n (0 = free), n, and (n, N) COGs."""
    size = occ.size
    ndim = shape.size
    stride = np.ones(ndim, np.int64)
    for j in range(ndim - 2, -1, -1):
        stride[j] = stride[j + 1] * shape[j + 1]
    parent = np.arange(size)
    idx = np.zeros(ndim, np.int64)  # grid coordinates of f, advanced like an odometer (no divisions)
    for f in range(size):
        if occ[f]:
            for j in range(ndim):
                if idx[j] > 0 and occ[f - stride[j]]:
                    ra, rb = _root(parent, f), _root(parent, f - stride[j])
                    if ra != rb:
                        if ra < rb:
                            parent[rb] = ra
                        else:
                            parent[ra] = rb
        j = ndim - 1
        while j >= 0:
            idx[j] += 1
            if idx[j] < shape[j]:
                break
            idx[j] = 0
            j -= 1
    labels = np.zeros(size, np.int32)
    n = 0
    for f in range(size):  # roots are the smallest member, so a root is always met before its members
        if occ[f]:
            r = _root(parent, f)
            if r == f:
                n += 1
                labels[f] = n
            else:
                labels[f] = labels[r]
    sums = np.zeros((n, ndim))
    counts = np.zeros(n)
    idx[:] = 0
    for f in range(size):
        lab = labels[f]
        if lab:
            counts[lab - 1] += 1.0
            for j in range(ndim):
                sums[lab - 1, j] += axes2d[j, idx[j]]
        j = ndim - 1
        while j >= 0:
            idx[j] += 1
            if idx[j] < shape[j]:
                break
            idx[j] = 0
            j -= 1
    for i in range(n):
        for j in range(ndim):
            sums[i, j] /= counts[i]
    return labels, n, sums


def _axes2d(shape: tuple[int, ...], axes: tuple[FloatArray, ...] | None) -> FloatArray:
    out = np.zeros((len(shape), max(shape) if shape else 0))
    if axes is not None:
        for j, a in enumerate(axes):
            out[j, : a.size] = a
    return out


def label_with_cogs(occupied: NDArray[np.bool_], axes: tuple[FloatArray, ...] | None = None
                    ) -> tuple[IntArray, int, FloatArray]:
    """Face-connected components (labels 1..n, 0 elsewhere, in the grid's shape), n, and their COGs."""
    occ = np.ascontiguousarray(occupied, dtype=bool)
    if occ.ndim == 0:
        raise ValueError("need at least one axis")
    labels, n, cog = _label(occ.reshape(-1), np.asarray(occ.shape, dtype=np.int64), _axes2d(occ.shape, axes))
    return labels.reshape(occ.shape), int(n), cog


def label_components(occupied: NDArray[np.bool_]) -> tuple[IntArray, int]:
    """Face-connected components: labels 1..n on occupied cells, 0 elsewhere."""
    labels, n, _ = label_with_cogs(occupied)
    return labels, n


@dataclass(frozen=True)
class ClusterSet:
    """The clusters of one snapshot: labels, COG B_i and matched velocity V_i per label (row i-1)."""

    labels: IntArray
    count: int
    cog: FloatArray
    """(count, N) B_i in joint coordinates."""
    velocity: FloatArray
    """(count, N) V_i = dB_i/dt; zero for clusters seen for the first time."""
    stamp: float
    seq: int


def cluster_cogs(labels: IntArray, n: int, axes: tuple[FloatArray, ...]) -> FloatArray:
    """Mean cell-centre position of each label 1..n."""
    if n == 0:
        return np.zeros((0, len(axes)))
    idx = np.nonzero(labels)
    lab = labels[idx]
    counts = np.bincount(lab, minlength=n + 1)[1:].astype(float)
    cols = [np.bincount(lab, weights=axes[j][idx[j]], minlength=n + 1)[1:] / counts for j in range(len(axes))]
    return np.stack(cols, axis=1)


def match_clusters(prev: ClusterSet, labels: IntArray, n: int, cog: FloatArray, gate: float) -> NDArray[np.intp]:
    """Previous label (1-based, 0 = new) of each current cluster: most overlapping cells, else nearest COG
    within ``gate`` (a fast obstacle may not overlap its previous image)."""
    out = np.zeros(n, dtype=np.intp)
    if n == 0 or prev.count == 0 or prev.labels.shape != labels.shape:
        return out
    both = (labels > 0) & (prev.labels > 0)
    if both.any():
        key = labels[both].astype(np.int64) * (prev.count + 1) + prev.labels[both]
        keys, counts = np.unique(key, return_counts=True)
        order = np.lexsort((-counts, keys // (prev.count + 1)))
        cur_l, prev_l = keys[order] // (prev.count + 1), keys[order] % (prev.count + 1)
        first = np.ones(order.size, dtype=bool)
        first[1:] = cur_l[1:] != cur_l[:-1]
        out[cur_l[first] - 1] = prev_l[first]
    for i in np.nonzero(out == 0)[0]:
        d = np.linalg.norm(prev.cog - cog[i], axis=1)
        j = int(np.argmin(d))
        if d[j] <= gate:
            out[i] = j + 1
    return out


def analyse(snapshot: CObstacleSnapshot, prev: ClusterSet | None, gate: float) -> ClusterSet:
    """Label, compute COGs and, against the previous analysis, V_i = (B_i - B_i,prev) / (stamp - stamp_prev)."""
    labels, n, cog = label_with_cogs(snapshot.occupied, snapshot.axes)
    vel = np.zeros_like(cog)
    if prev is not None and snapshot.stamp > prev.stamp:
        m = match_clusters(prev, labels, n, cog, gate)
        seen = m > 0
        vel[seen] = (cog[seen] - prev.cog[m[seen] - 1]) / (snapshot.stamp - prev.stamp)
    return ClusterSet(labels, n, cog, vel, snapshot.stamp, snapshot.seq)


def warm_up() -> None:
    """Compile (or load from numba's cache) the labeller before the loop starts."""
    label_with_cogs(np.ones((2, 2), dtype=bool))
