"""Cluster-velocity C-Forces (paper §III-A/B, eqs. 3-4): F_RS plus a push along each near cluster's
COG-to-q direction, scaled by how fast that cluster closes on q.

    I_i = (q - B_i)/||q - B_i||                                    (from the COG towards q)
    'cog' (eq. 3):  F_R = F_RS + K sum_i <V_i, I_i> I_i            (|V_i| cos theta_i = <V_i, I_i>)
    'rel' (eq. 4):  F_R = F_RS + K sum_i <V_i - qd, I_i> I_i       (|V_i| cos theta_i - |qd| cos phi_i)

Sign: a cluster approaching q moves along +I_i, so <V_i, I_i> > 0 and the term pushes q further along I_i,
away from it; q moving towards the cluster (qd along -I_i) adds to the push in 'rel'. A receding cluster
gives a negative term (a pull), as the paper writes it; ``approach_only`` drops those. Only clusters with a
cell within the radius of q act (the paper's "clusters near q"). Labelling and COG tracking run once per
snapshot (``prepare``), the per-cycle part is one neighbourhood lookup.
"""

from __future__ import annotations

import numpy as np

from controller.cobstacle import CObstacleSnapshot

from .base import FloatArray, Limits, clamp, snapshot_key
from .clusters import ClusterSet, analyse
from .distance import DistanceFn
from .neighbourhood import neighbourhood
from .static import f_rs_from


def cluster_term(q: FloatArray, qd: FloatArray | None, cog: FloatArray, vel: FloatArray, k: float,
                 approach_only: bool = False) -> FloatArray:
    """K sum_i <V_i - qd, I_i> I_i over the given clusters (qd None: eq. 3, else eq. 4)."""
    if cog.shape[0] == 0:
        return np.zeros(q.size)
    off = q[None, :] - cog
    norm = np.linalg.norm(off, axis=1)
    ok = norm > 0.0
    if not ok.all():
        off, norm, vel = off[ok], norm[ok], vel[ok]
    unit = off / norm[:, None]
    rel = vel if qd is None else vel - qd[None, :]
    s = np.einsum("ij,ij->i", rel, unit)
    if approach_only:
        s = np.maximum(s, 0.0)
    return np.asarray(k * (s @ unit), dtype=float)


class ClusterCForce:
    """methods 'cog' (eq. 3) and 'rel' (eq. 4)."""

    def __init__(self, ks: float, k: float, radius: float, d: DistanceFn, limits: Limits, gate: float,
                 relative: bool, approach_only: bool = False) -> None:
        self.ks, self.k, self.radius, self.d, self.limits = ks, k, radius, d, limits
        self.gate, self.relative, self.approach_only = gate, relative, approach_only
        self.name = "rel" if relative else "cog"
        self._clusters: ClusterSet | None = None

    def prepare(self, snapshot: CObstacleSnapshot) -> None:
        """Label and track the clusters of a new snapshot (idempotent; may run off the loop thread)."""
        cur = self._clusters
        if cur is not None and (cur.seq, cur.stamp) == snapshot_key(snapshot):
            return
        self._clusters = analyse(snapshot, cur, self.gate)

    def __call__(self, snapshot: CObstacleSnapshot | None, q: FloatArray, qd: FloatArray, t: float) -> FloatArray:
        q = np.asarray(q, dtype=float)
        if snapshot is None:
            return np.zeros(q.size)
        self.prepare(snapshot)
        cl = self._clusters
        nb = neighbourhood(snapshot, q, self.radius)
        f = f_rs_from(nb, self.ks, self.d)
        if cl is not None and nb.count and cl.count:
            near = np.unique(cl.labels[nb.index]) - 1
            near = near[near >= 0]
            f = f + cluster_term(q, np.asarray(qd, dtype=float) if self.relative else None,
                                 cl.cog[near], cl.velocity[near], self.k, self.approach_only)
        return clamp(f, self.limits(q.size))

    def reset(self) -> None:
        self._clusters = None

    @property
    def clusters(self) -> ClusterSet | None:
        return self._clusters
