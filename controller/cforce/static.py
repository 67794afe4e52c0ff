"""F_RS (paper §III): each occupied cell within the radius pushes q away with magnitude K_S / d(C_i, q).

    F_RS(q) = K_S * sum_i 1/d(C_i, q) * U_i,   U_i = (q - C_i) / ||q - C_i||

Note the sum grows with the number of cells, so K_S depends on the grid resolution (as in the paper).
``repulsive_static``/``f_rs_from`` are the numpy reference; the C-Force objects use the compiled kernel.
"""

from __future__ import annotations

import numpy as np

from controller.cforce.base import FloatArray, Limits, clamp
from controller.cforce.distance import DistanceFn, DistanceSpec
from controller.cforce.history import GridCache
from controller.cforce.kernel import local_stats
from controller.cforce.neighbourhood import Neighbourhood, neighbourhood
from controller.perception.cobstacle import CObstacleSnapshot


def f_rs_from(nb: Neighbourhood, ks: float, d: DistanceFn, radius: float = 0.0) -> FloatArray:
    """``radius``: the C-Force radius, needed only when ``d`` is a tapered :class:`DistanceSpec`."""
    if nb.count == 0:
        return np.zeros(nb.offsets.shape[1])
    w = ks / (d(nb.dist) * nb.dist)  # K_S/d times 1/||q-C|| to normalise q-C into U_i
    if isinstance(d, DistanceSpec) and d.taper:
        w = w * d.window(nb.dist, radius)
    return np.asarray(w @ nb.offsets, dtype=float)


def repulsive_static(snapshot: CObstacleSnapshot, q: FloatArray, ks: float, radius: float, d: DistanceFn) -> FloatArray:
    """Unclamped F_RS of one snapshot at q (numpy reference implementation)."""
    return f_rs_from(neighbourhood(snapshot, q, radius), ks, d, radius)


class StaticCForce:
    """method 'rs': F_RS of the newest snapshot; no history."""

    name = "rs"

    def __init__(self, ks: float, radius: float, d: DistanceSpec, limits: Limits) -> None:
        self.ks, self.radius, self.d, self.limits = ks, radius, d, limits
        self._grid = GridCache()

    def __call__(self, snapshot: CObstacleSnapshot | None, q: FloatArray, qd: FloatArray, t: float) -> FloatArray:
        if snapshot is None:
            return np.zeros(np.shape(q))
        st = local_stats(self._grid.get(snapshot), q, self.radius, self.ks, self.d)
        return clamp(st.f_rs, self.limits(st.f_rs.size))

    def prepare(self, snapshot: CObstacleSnapshot) -> None:
        self._grid.get(snapshot)

    def reset(self) -> None:
        self._grid.reset()
