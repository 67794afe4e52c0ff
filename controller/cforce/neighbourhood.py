"""The occupied cells within the C-Force radius of q, found by slicing only the grid window around q.

Cost scales with the window ((2r/cell)^N cells), not the grid: at 64^3 cells and r = 0.35 rad the window is
about 23^3 cells. Axes must be sorted ascending (they are cell centres of a regular grid).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.perception.cobstacle import CObstacleSnapshot

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Neighbourhood:
    offsets: FloatArray
    """(M, N) q - C_i for the occupied cells with 0 < ||q - C_i|| <= radius."""
    dist: FloatArray
    """(M,) ||q - C_i||."""
    index: tuple[NDArray[np.intp], ...]
    """Grid indices of those cells (to look up labels or other per-cell data)."""

    @property
    def count(self) -> int:
        return int(self.dist.size)

    @property
    def directions(self) -> FloatArray:
        """U_i = (q - C_i)/||q - C_i||: from the cell towards q, i.e. away from the obstacle."""
        return self.offsets / self.dist[:, None]


def window_slices(axes: tuple[FloatArray, ...], q: FloatArray, radius: float) -> tuple[slice, ...]:
    return tuple(
        slice(int(np.searchsorted(a, qj - radius, "left")), int(np.searchsorted(a, qj + radius, "right")))
        for a, qj in zip(axes, q, strict=True)
    )


def neighbourhood(snapshot: CObstacleSnapshot, q: FloatArray, radius: float) -> Neighbourhood:
    """Occupied cells within ``radius`` of q. A cell exactly at q has no direction and is skipped."""
    q = np.asarray(q, dtype=float)
    n = q.size
    if snapshot.ndim != n:
        raise ValueError(f"snapshot is {snapshot.ndim}-D but q has {n} joints")
    win = window_slices(snapshot.axes, q, radius)
    sub = snapshot.occupied[win]
    local = np.nonzero(sub)
    if local[0].size == 0:
        return Neighbourhood(np.zeros((0, n)), np.zeros(0), tuple(np.zeros(0, np.intp) for _ in range(n)))
    index = tuple(li + w.start for li, w in zip(local, win, strict=True))
    centres = np.stack([snapshot.axes[j][index[j]] for j in range(n)], axis=1)
    offsets = q[None, :] - centres
    dist = np.sqrt(np.einsum("ij,ij->i", offsets, offsets))
    keep = (dist <= radius) & (dist > 0.0)
    if not keep.all():
        offsets, dist = offsets[keep], dist[keep]
        index = tuple(i[keep] for i in index)
    return Neighbourhood(offsets, dist, index)
