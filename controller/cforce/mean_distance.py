"""MD C-Force (paper §III-C): no COG; the near cells' mean direction and the change of their mean distance.

    V    = normalised (1/N_C) sum_i U_i                 (the paper calls it a unit vector, so we normalise)
    d_M  = (1/N_C) sum_i (q - C_i)                     (signed mean distance per axis j)
    dd_M/dt = (d_M(t - dt) - d_M(t)) / dt              (paper: sum_j (d_M,j(t) - d_M,j(t+dt))/dt q_j)
    F_R  = F_RS + K <dd_M/dt, V> V

Sign: with d_M signed (q minus the cells' centroid), an obstacle closing on q shrinks |d_M| along V, so
<dd_M/dt, V> > 0 and the term pushes q along V, away from it. (With unsigned |q_j - C_ij| the paper's
formula would pull q into an approaching obstacle.) Both means are taken at the current q over the current
and the previous snapshot, so the term measures obstacle motion only, changes only when a snapshot arrives or
q moves, and is exactly zero for a static obstacle (same trajectory as F_RS, as the paper says for Fig. 7).
"""

from __future__ import annotations

import numpy as np

from controller.cobstacle import CObstacleSnapshot

from .base import FloatArray, Limits, clamp
from .distance import DistanceFn
from .history import SnapshotPair
from .neighbourhood import Neighbourhood, neighbourhood
from .static import f_rs_from


def mean_direction(nb: Neighbourhood) -> FloatArray:
    """Unit V from the mean of the U_i; zero when there are no cells or they cancel out."""
    if nb.count == 0:
        return np.zeros(nb.offsets.shape[1])
    v = nb.directions.mean(axis=0)
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else np.zeros_like(v)


def mean_distance(nb: Neighbourhood) -> FloatArray:
    """d_M,j = mean over the near cells of (q_j - C_i,j)."""
    return np.asarray(nb.offsets.mean(axis=0), dtype=float)


def md_term(nb_prev: Neighbourhood, nb_cur: Neighbourhood, dt: float, k: float,
            approach_only: bool = False) -> FloatArray:
    """K <dd_M/dt, V> V; zero without cells in both snapshots or a positive dt."""
    n = nb_cur.offsets.shape[1]
    if nb_prev.count == 0 or nb_cur.count == 0 or dt <= 0.0:
        return np.zeros(n)
    v = mean_direction(nb_cur)
    rate = (mean_distance(nb_prev) - mean_distance(nb_cur)) / dt
    s = float(rate @ v)
    if approach_only:
        s = max(s, 0.0)
    return k * s * v


class MeanDistanceCForce:
    name = "md"

    def __init__(self, ks: float, k: float, radius: float, d: DistanceFn, limits: Limits,
                 approach_only: bool = False) -> None:
        self.ks, self.k, self.radius, self.d, self.limits = ks, k, radius, d, limits
        self.approach_only = approach_only
        self.history = SnapshotPair()

    def prepare(self, snapshot: CObstacleSnapshot) -> None:
        self.history.update(snapshot)

    def __call__(self, snapshot: CObstacleSnapshot | None, q: FloatArray, qd: FloatArray, t: float) -> FloatArray:
        q = np.asarray(q, dtype=float)
        if snapshot is None:
            return np.zeros(q.size)
        self.history.update(snapshot)
        nb = neighbourhood(snapshot, q, self.radius)
        f = f_rs_from(nb, self.ks, self.d)
        prev = self.history.previous
        if prev is not None and nb.count:
            f = f + md_term(neighbourhood(prev, q, self.radius), nb, self.history.dt, self.k, self.approach_only)
        return clamp(f, self.limits(q.size))

    def reset(self) -> None:
        self.history.reset()
