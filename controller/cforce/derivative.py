"""PD C-Force (paper §III-C): F_R = F_RS(q, t) + K (F_RS(q, t) - F_RS(q, t - dt)) / dt.

The derivative is over perception updates: dt is the time between the current and the previous snapshot's
stamps, and both F_RS are evaluated at the *current* q. So there is no derivative kick between updates (a
per-cycle difference would be zero on most cycles and a 1/period spike when a snapshot lands); the term is a
pure obstacle-motion rate, zero for a static obstacle, and only steps when a new snapshot arrives.
"""

from __future__ import annotations

import numpy as np

from controller.cforce.base import FloatArray, clamp
from controller.cforce.history import SnapshotRateCForce
from controller.cforce.kernel import local_stats
from controller.perception.cobstacle import CObstacleSnapshot


def pd_term(f_prev: FloatArray, f_cur: FloatArray, dt: float, k: float, approach_only: bool = False) -> FloatArray:
    """K (F_RS,cur - F_RS,prev)/dt; with ``approach_only`` a rate against F_RS (obstacle receding) is dropped."""
    if dt <= 0.0:
        return np.zeros_like(f_cur)
    term = k * (f_cur - f_prev) / dt
    if approach_only and float(term @ f_cur) < 0.0:
        return np.zeros_like(f_cur)
    return np.asarray(term, dtype=float)


class DerivativeCForce(SnapshotRateCForce):
    name = "pd"

    def __call__(self, snapshot: CObstacleSnapshot | None, q: FloatArray, qd: FloatArray, t: float) -> FloatArray:
        q = np.asarray(q, dtype=float)
        if snapshot is None:
            return np.zeros(q.size)
        cur, prev, dt = self.updates(snapshot)
        f = local_stats(cur, q, self.radius, self.ks, self.d).f_rs
        if prev is not None:
            f_prev = local_stats(prev, q, self.radius, self.ks, self.d).f_rs
            f = f + pd_term(f_prev, f, dt, self.k, self.approach_only)
        return clamp(f, self.limits(q.size))
