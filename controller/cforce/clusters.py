"""C-obstacle clusters (paper §III-A): connected components, their COGs B_i, tracked across snapshots.

Labelling works in any dimension without scipy: OpenCV labels each 2-D slice (last two axes, 4-connected),
then a small union-find merges labels that touch across the leading axes (face connectivity, i.e. 6-connected
in 3-D). Done once per snapshot; at 64^3 it costs a few milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from controller.cobstacle import CObstacleSnapshot

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int32]


def _find(parent: list[int], a: int) -> int:
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


def label_components(occupied: NDArray[np.bool_]) -> tuple[IntArray, int]:
    """Face-connected components: labels 1..n on occupied cells, 0 elsewhere."""
    occ = np.ascontiguousarray(occupied, dtype=bool)
    if occ.ndim == 0:
        raise ValueError("need at least one axis")
    if occ.ndim == 1:
        starts = occ & ~np.concatenate([[False], occ[:-1]])
        lab = (np.cumsum(starts) * occ).astype(np.int32)
        return lab, int(starts.sum())
    if occ.ndim == 2:
        n, lab2 = cv2.connectedComponents(occ.astype(np.uint8), connectivity=4, ltype=cv2.CV_32S)
        return lab2.astype(np.int32, copy=False), int(n) - 1
    lead = occ.shape[:-2]
    flat = occ.reshape((-1,) + occ.shape[-2:])
    lab = np.zeros(flat.shape, dtype=np.int32)
    u8 = flat.view(np.uint8)
    offset = 0
    for k in np.nonzero(flat.any(axis=(1, 2)))[0]:
        n, lk = cv2.connectedComponents(u8[k], connectivity=4, ltype=cv2.CV_32S)
        lk[lk > 0] += offset
        lab[k] = lk
        offset += int(n) - 1
    if offset == 0:
        return lab.reshape(occ.shape), 0
    lab = lab.reshape(occ.shape)
    pairs = []
    for ax in range(len(lead)):
        a = np.moveaxis(lab, ax, 0)
        x, y = a[:-1], a[1:]
        touch = (x > 0) & (y > 0) & (x != y)
        if touch.any():
            pairs.append(np.unique(x[touch].astype(np.int64) * (offset + 1) + y[touch]))
    parent = list(range(offset + 1))
    if pairs:
        keys = np.unique(np.concatenate(pairs))
        for u, v in zip((keys // (offset + 1)).tolist(), (keys % (offset + 1)).tolist(), strict=True):
            ru, rv = _find(parent, u), _find(parent, v)
            if ru != rv:
                parent[max(ru, rv)] = min(ru, rv)
    roots = np.array([_find(parent, i) for i in range(offset + 1)], dtype=np.int64)
    uniq, compact = np.unique(roots, return_inverse=True)  # root 0 (background) sorts first -> 0
    return compact.astype(np.int32)[lab], int(uniq.size - 1)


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
    labels, n = label_components(snapshot.occupied)
    cog = cluster_cogs(labels, n, snapshot.axes)
    vel = np.zeros_like(cog)
    if prev is not None and snapshot.stamp > prev.stamp:
        m = match_clusters(prev, labels, n, cog, gate)
        seen = m > 0
        vel[seen] = (cog[seen] - prev.cog[m[seen] - 1]) / (snapshot.stamp - prev.stamp)
    return ClusterSet(labels, n, cog, vel, snapshot.stamp, snapshot.seq)
