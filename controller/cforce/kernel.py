"""Compiled per-cycle scan: every statistic the C-Forces need from the cells within the radius, in one pass.

Why compiled: the numpy version (neighbourhood.py, kept as the reference the tests compare with) costs
~90-400 µs per call at 32^3-64^3 from a dozen temporaries; this loop visits the index window around q once,
skips rows outside the ball, and costs a few µs to a few tens of µs (benchmarks/cforce.json).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from controller.cforce.distance import DistanceSpec
from controller.perception.cobstacle import CObstacleSnapshot

FloatArray = NDArray[np.float64]

_NO_LABELS = np.zeros(1, dtype=np.int32)


@njit(cache=True, nogil=True, inline="always")
def _first_at_least(a: FloatArray, row: int, n: int, x: float) -> int:
    """First index i < n with a[row, i] >= x (n if none); a[row] ascending."""
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[row, mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, nogil=True, inline="always")
def _first_above(a: FloatArray, row: int, n: int, x: float) -> int:
    """First index i < n with a[row, i] > x (n if none)."""
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[row, mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, nogil=True)
def _scan(occ: NDArray[np.bool_], shape: NDArray[np.int64], axes2d: FloatArray, q: FloatArray,
          labels: NDArray[np.int32], par: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """out = [F_RS (N), sum(q - C_i) (N), sum U_i (N), count]; hits[l] = a cell of label l is within radius.

    par = [radius, K_S, distance kind code, shift, d_min, number of labels (0: no labels), taper (0/1)]; packed
    because every argument costs dispatch time. With taper each cell's K_S/d is scaled by (1 - r/radius)^2.
    """
    radius, ks, kind, shift, d_min, n_labels = par[0], par[1], int(par[2]), par[3], par[4], int(par[5])
    taper = par[6] > 0.0
    n = q.shape[0]
    out = np.zeros(3 * n + 1)
    hits = np.zeros(n_labels + 1, dtype=np.bool_)
    lo = np.empty(n, np.int64)
    hi = np.empty(n, np.int64)
    for j in range(n):
        lo[j] = _first_at_least(axes2d, j, shape[j], q[j] - radius)
        hi[j] = _first_above(axes2d, j, shape[j], q[j] + radius)
        if lo[j] >= hi[j]:
            return out, hits
    stride = np.ones(n, np.int64)
    for j in range(n - 2, -1, -1):
        stride[j] = stride[j + 1] * shape[j + 1]
    r2max = radius * radius
    last = n - 1
    idx = lo.copy()
    off = np.empty(n)
    while True:
        # one row along the last axis; rows whose leading-axes distance already exceeds the radius are skipped
        base = 0
        lead2 = 0.0
        for j in range(last):
            off[j] = q[j] - axes2d[j, idx[j]]
            lead2 += off[j] * off[j]
            base += idx[j] * stride[j]
        if lead2 <= r2max:
            half = math.sqrt(r2max - lead2)  # the ball's chord along the last axis
            i0 = _first_at_least(axes2d, last, shape[last], q[last] - half)
            i1 = _first_above(axes2d, last, shape[last], q[last] + half)
            for i in range(i0, i1):
                flat = base + i
                if not occ[flat]:
                    continue
                o = q[last] - axes2d[last, i]
                r2 = lead2 + o * o
                if r2 > r2max or r2 == 0.0:
                    continue
                r = math.sqrt(r2)
                if kind == 0:
                    d = r
                elif kind == 1:
                    d = r2
                else:
                    d = r - shift
                d = max(d, d_min)
                w = ks / (d * r)
                if taper:
                    c = 1.0 - r / radius
                    w *= c * c
                off[last] = o
                for j in range(n):
                    out[j] += w * off[j]
                    out[n + j] += off[j]
                    out[2 * n + j] += off[j] / r
                out[3 * n] += 1.0
                if n_labels > 0:
                    hits[labels[flat]] = True
        # odometer over the leading axes
        j = last - 1
        while j >= 0:
            idx[j] += 1
            if idx[j] < hi[j]:
                break
            idx[j] = lo[j]
            j -= 1
        if j < 0:
            break
    return out, hits


@dataclass(frozen=True)
class Grid:
    """A snapshot laid out for the kernel once (flat occupancy, padded axes), reused every cycle."""

    snapshot: CObstacleSnapshot
    occ: NDArray[np.bool_]
    shape: NDArray[np.int64]
    axes2d: FloatArray

    @classmethod
    def of(cls, s: CObstacleSnapshot) -> Grid:
        occ = np.ascontiguousarray(s.occupied, dtype=bool).reshape(-1)
        shape = np.asarray(s.occupied.shape, dtype=np.int64)
        axes2d = np.full((len(s.axes), int(shape.max()) if shape.size else 0), np.inf)
        for j, a in enumerate(s.axes):
            axes2d[j, : a.size] = a
        return cls(s, occ, shape, axes2d)


class LocalStats(NamedTuple):
    """What one scan found (a NamedTuple: built every cycle, so cheap to make)."""

    f_rs: FloatArray
    """Unclamped F_RS at q."""
    sum_offsets: FloatArray
    """sum_i (q - C_i): divide by count for the MD mean distance d_M."""
    sum_directions: FloatArray
    """sum_i U_i: its direction is the MD mean direction V."""
    n_cells: int
    hits: NDArray[np.bool_]
    """hits[l]: label l has a cell within the radius (only when labels were given)."""


def local_stats(g: Grid, q: FloatArray, radius: float, ks: float, d: DistanceSpec,
                labels: NDArray[np.int32] | None = None, n_labels: int = 0) -> LocalStats:
    q = np.ascontiguousarray(q, dtype=np.float64)
    if q.size != g.shape.size:
        raise ValueError(f"snapshot is {g.shape.size}-D but q has {q.size} joints")
    if labels is None or n_labels == 0:
        labels, n_labels = _NO_LABELS, 0
    par = np.array((radius, ks, d.code, d.shift, d.d_min, n_labels, 1.0 if d.taper else 0.0), dtype=np.float64)
    out, hits = _scan(g.occ, g.shape, g.axes2d, q, labels, par)
    n = q.size
    return LocalStats(out[:n], out[n:2 * n], out[2 * n:3 * n], int(out[3 * n]), hits)


_warm = False


def warm_up() -> None:
    """Compile (or load from numba's cache) the scan now, so the first loop cycle does not pay for it."""
    global _warm
    if _warm:
        return
    s = CObstacleSnapshot(np.ones((3, 3), dtype=bool), (np.arange(3.0), np.arange(3.0)), 0.0)
    local_stats(Grid.of(s), np.array([0.5, 0.5]), 1.0, 1.0, DistanceSpec("linear"))
    _warm = True
