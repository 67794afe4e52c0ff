"""Growing a remembered C-obstacle by how far a body could have moved since it was seen (issue 20).

A body seen at time t_c may, by ``now``, have moved delta = v_h (now - t_c) towards the arm. Every point p of
the arm satisfies |dp| <= sum_j rho_j |dq_j| with rho_j the distance from joint j to the farthest point of
the arm (the Jacobian column bound), so box-dilating the C-obstacle by r_j = ceil(delta / (rho_j cell_j))
cells along axis j covers every configuration the moved body could reach at the arm's far end
(docs/supervisor.md: derivation and where it under-grows). Used by the vision-lost fallback
(``controller.safety.vision_fallback``) and by the fusion of several cameras for a camera whose frames
stopped (``controller.perception.fusion``); pure numpy, no state.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from controller.control.arm_model import ArmModel
from controller.perception.cobstacle import CObstacleSnapshot

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def cspace_levers(arm: ArmModel) -> FloatArray:
    """rho_j: distance from joint j to the farthest point of the arm (sum of distal lengths + half width)."""
    tail = np.cumsum(arm.lengths[::-1])[::-1]
    return np.asarray(tail + 0.5 * float(np.max(arm.widths)), dtype=float)


def growth_cells(delta_m: float, levers: FloatArray, cell: FloatArray) -> tuple[int, ...]:
    """Cells per axis a body that moved ``delta_m`` grows the C-obstacle by (see the module docstring)."""
    if not delta_m > 0.0:
        return tuple(0 for _ in levers)
    return tuple(int(math.ceil(delta_m / (float(r) * float(c)) - 1e-9)) if c > 0 else 0
                 for r, c in zip(levers, cell, strict=True))


def dilate(occ: BoolArray, cells: tuple[int, ...]) -> BoolArray:
    """Box dilation, separable: along each axis j a max filter of half-width cells[j]. Each axis is one
    running count (a cell is set when the window [i - r, i + r] holds any set cell): the cost does not grow
    with r, which matters because this runs on the loop thread (at 64^3 with r ~ 30 the shift-and-or form
    took tens of ms)."""
    out = np.asarray(occ, dtype=bool)
    for axis, r in enumerate(cells):
        n = out.shape[axis]
        r = min(int(r), n - 1)
        if r <= 0:
            continue
        c = np.cumsum(out, axis=axis, dtype=np.int32)
        pad = [(0, 0)] * out.ndim
        pad[axis] = (1, 0)
        c = np.pad(c, pad)  # c[k] = set cells before index k (k = 0..n)
        pad[axis] = (r, r)
        c = np.pad(c, pad, mode="edge")  # c[k] = count before clip(k - r, 0, n)
        hi = [slice(None)] * out.ndim
        lo = [slice(None)] * out.ndim
        hi[axis], lo[axis] = slice(2 * r + 1, 2 * r + 1 + n), slice(0, n)
        out = c[tuple(hi)] > c[tuple(lo)]  # any set cell in [i - r, i + r]
    return out if out is not occ else occ.copy()


def guard_cells(snap: CObstacleSnapshot, q: FloatArray) -> FloatArray:
    """(M, N) |index offset| of every occupied cell from q, in cells (fractional)."""
    idx = np.nonzero(snap.occupied)
    if idx[0].size == 0:
        return np.zeros((0, snap.ndim))
    cell = snap.cell_size
    cols = []
    for j, i in enumerate(idx):
        a = snap.axes[j]
        cols.append(np.abs(a[i] - float(q[j])) / (cell[j] if cell[j] > 0 else 1.0))
    return np.stack(cols, axis=1)


def clear_growth(offsets: FloatArray, want: tuple[int, ...], levers: FloatArray, cell: FloatArray,
                 delta_m: float) -> tuple[tuple[int, ...], float]:
    """The largest growth <= ``want`` (by shrinking delta) that leaves q's own cell box (|offset| < 1 cell on
    every axis) free; returns (cells, delta actually used)."""
    def clear(r: tuple[int, ...]) -> bool:
        return offsets.size == 0 or bool(np.min(np.max(offsets - np.asarray(r, dtype=float), axis=1)) >= 1.0)

    if clear(want):
        return want, delta_m
    # candidate deltas: the breakpoints where some axis gains a cell, below delta_m, largest first
    cands = sorted({n * float(r) * float(c) for r, c, w in zip(levers, cell, want, strict=True)
                    for n in range(0, w + 1) if n * float(r) * float(c) < delta_m}, reverse=True)
    # Trying every candidate against every occupied cell cost ~100 ms on a 40 %-occupied 32^3 map (it runs on
    # the loop thread when vision is lost: past the boards' 50 ms watchdog). Instead, once over the cells:
    # cell i blocks a growth d when on every axis r_j(d) >= floor(offset_ij), i.e. when d > T_i =
    # max_j (floor(offset_ij) - 1 + 1e-9) u_j (u = lever x cell; an axis with floor(offset) = 0 always
    # blocks). So every d <= min_i T_i is clear; the exact test confirms, from two candidates above it down.
    start = _first_clear_candidate(offsets, levers, cell, cands)
    for d in cands[start:]:
        r = growth_cells(d, levers, cell)
        if clear(r):
            return r, d
    return tuple(0 for _ in want), 0.0


def _first_clear_candidate(offsets: FloatArray, levers: FloatArray, cell: FloatArray, cands: list[float]) -> int:
    """Index into ``cands`` (descending) from which the exact test need run: two above the largest candidate
    the per-cell thresholds say is clear (float rounding at a breakpoint cannot skip a clear one)."""
    if offsets.size == 0 or not cands:
        return 0
    u = np.asarray(levers, dtype=float) * np.asarray(cell, dtype=float)
    k = np.floor(offsets)
    with np.errstate(invalid="ignore"):
        t = np.where(k >= 1.0, np.where(u > 0.0, (k - 1.0 + 1e-9) * u, np.inf), -np.inf)
    d_star = float(t.max(axis=1).min())
    first = next((i for i, d in enumerate(cands) if d <= d_star), len(cands))
    return max(0, first - 2)


def arm_cap_m(snap: CObstacleSnapshot, q: FloatArray, levers: FloatArray, growth_max_m: float,
              clear_m: float = 0.0) -> float:
    """The largest growth (m, <= ``growth_max_m``) that leaves q's own cell box free, less ``clear_m``: a
    C-obstacle that contains q gives the C-Force no direction to push the arm, and one grown right up to it
    pushes the held arm at F_R's clamp (``perception.fallback_growth_clear_m``, docs/supervisor.md)."""
    top = growth_cells(growth_max_m, levers, snap.cell_size)
    return max(0.0, clear_growth(guard_cells(snap, q), top, levers, snap.cell_size, growth_max_m)[1] - clear_m)
