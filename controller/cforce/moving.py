"""Cluster-velocity C-Forces (paper §III-A/B, eqs. 3-4): F_RS plus a push along each near cluster's
COG-to-q direction, scaled by how fast that cluster closes on q.

    I_i = (q - B_i)/||q - B_i||                                    (from the COG towards q)
    'cog' (eq. 3):  F_R = F_RS + K sum_i <V_i, I_i> I_i            (|V_i| cos theta_i = <V_i, I_i>)
    'rel' (eq. 4):  F_R = F_RS + K sum_i <V_i - qd, I_i> I_i       (|V_i| cos theta_i - |qd| cos phi_i)

Sign: a cluster approaching q moves along +I_i, so <V_i, I_i> > 0 and the term pushes q further along I_i,
away from it; q moving towards the cluster (qd along -I_i) adds to the push in 'rel'. A receding cluster
gives a negative term (a pull), as the paper writes it; ``approach_only`` drops those. Only clusters with a
cell within the radius of q act (the paper's "clusters near q"). Labelling and COG tracking run once per
snapshot (``prepare``); the per-cycle part is one kernel scan that also reports which labels are near.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.cforce.base import FloatArray, Limits, clamp
from controller.cforce.clusters import ClusterSet, analyse
from controller.cforce.distance import DistanceSpec
from controller.cforce.history import same_update
from controller.cforce.kernel import Grid, local_stats
from controller.perception.cobstacle import CObstacleSnapshot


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


@dataclass(frozen=True)
class _Prepared:
    grid: Grid
    clusters: ClusterSet
    flat_labels: NDArray[np.int32]
    before: ClusterSet | None
    """The clusters this set was tracked against (to redo a refreshed update with the same seq/stamp)."""


class ClusterCForce:
    """methods 'cog' (eq. 3) and 'rel' (eq. 4)."""

    def __init__(self, ks: float, k: float, radius: float, d: DistanceSpec, limits: Limits, gate: float,
                 relative: bool, approach_only: bool = False) -> None:
        self.ks, self.k, self.radius, self.d, self.limits = ks, k, radius, d, limits
        self.gate, self.relative, self.approach_only = gate, relative, approach_only
        self.name = "rel" if relative else "cog"
        self._prep: _Prepared | None = None
        self._prev: _Prepared | None = None  # the one before _prep (a loop call racing a prepare uses it)

    def prepare(self, snapshot: CObstacleSnapshot) -> None:
        """Label and track the clusters of a new snapshot (idempotent; may run off the loop thread: the result
        is swapped in as one reference)."""
        cur = self._prep
        if cur is not None and cur.grid.snapshot is snapshot:
            return
        before = None if cur is None else (cur.before if same_update(cur.grid, snapshot) else cur.clusters)
        cl = analyse(snapshot, before, self.gate)
        self._prev = cur
        self._prep = _Prepared(Grid.of(snapshot), cl, np.ascontiguousarray(cl.labels, dtype=np.int32).reshape(-1),
                               before)

    def __call__(self, snapshot: CObstacleSnapshot | None, q: FloatArray, qd: FloatArray, t: float) -> FloatArray:
        q = np.asarray(q, dtype=float)
        if snapshot is None:
            return np.zeros(q.size)
        p = self._prep
        if p is None or p.grid.snapshot is not snapshot:
            prev = self._prev
            if prev is not None and prev.grid.snapshot is snapshot and p is not None and p.before is prev.clusters:
                p = prev  # prepared for the next snapshot meanwhile (perception thread): this one is still valid
            else:
                self.prepare(snapshot)
                p = self._prep
        assert p is not None
        st = local_stats(p.grid, q, self.radius, self.ks, self.d, p.flat_labels, p.clusters.count)
        f = st.f_rs
        if st.n_cells and p.clusters.count:
            near = np.nonzero(st.hits[1:])[0]
            f = f + cluster_term(q, np.asarray(qd, dtype=float) if self.relative else None,
                                 p.clusters.cog[near], p.clusters.velocity[near], self.k, self.approach_only)
        return clamp(f, self.limits(q.size))

    def reset(self) -> None:
        self._prep = self._prev = None

    @property
    def clusters(self) -> ClusterSet | None:
        return self._prep.clusters if self._prep is not None else None
