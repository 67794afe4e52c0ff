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

from controller.cforce.base import FloatArray, clamp
from controller.cforce.history import SnapshotRateCForce
from controller.cforce.kernel import local_stats
from controller.cforce.neighbourhood import Neighbourhood
from controller.perception.cobstacle import CObstacleSnapshot


def unit_or_zero(v: FloatArray) -> FloatArray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else np.zeros_like(v)


def mean_direction(nb: Neighbourhood) -> FloatArray:
    """Unit V from the mean of the U_i; zero when there are no cells or they cancel out (numpy reference)."""
    if nb.count == 0:
        return np.zeros(nb.offsets.shape[1])
    return unit_or_zero(nb.directions.mean(axis=0))


def mean_distance(nb: Neighbourhood) -> FloatArray:
    """d_M,j = mean over the near cells of (q_j - C_i,j) (numpy reference)."""
    return np.asarray(nb.offsets.mean(axis=0), dtype=float)


def md_term(d_prev: FloatArray, d_cur: FloatArray, v: FloatArray, dt: float, k: float,
            approach_only: bool = False) -> FloatArray:
    """K <dd_M/dt, V> V with dd_M/dt = (d_M,prev - d_M,cur)/dt; zero without a positive dt."""
    if dt <= 0.0:
        return np.zeros_like(v)
    s = float((d_prev - d_cur) @ v) / dt
    if approach_only:
        s = max(s, 0.0)
    return np.asarray(k * s * v, dtype=float)


class MeanDistanceCForce(SnapshotRateCForce):
    name = "md"

    def __call__(self, snapshot: CObstacleSnapshot | None, q: FloatArray, qd: FloatArray, t: float) -> FloatArray:
        q = np.asarray(q, dtype=float)
        if snapshot is None:
            return np.zeros(q.size)
        cur, prev, dt = self.updates(snapshot)
        st = local_stats(cur, q, self.radius, self.ks, self.d)
        f = st.f_rs
        if prev is not None and st.n_cells:
            sp = local_stats(prev, q, self.radius, 0.0, self.d)
            if sp.n_cells:
                v = unit_or_zero(st.sum_directions)
                f = f + md_term(sp.sum_offsets / sp.n_cells, st.sum_offsets / st.n_cells, v, dt, self.k,
                                self.approach_only)
        return clamp(f, self.limits(q.size))
