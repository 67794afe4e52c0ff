"""Brute-force references for tests and benchmarks: eq. 2 evaluated densely, cell by cell.

No index, no tiles, no pruning: for every pose of every link the full depth image of its capsule, with
the same rounding as the index, compared with the obstacle thresholds at every pixel. Slow on purpose.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .mapper import CObstacleMapper
from .raycast import render

Bool = NDArray[np.bool_]


def quantised_pose_maps(mapper: CObstacleMapper, seg: NDArray[np.float64],
                        radius: float) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Dense far and near (far counts, -1 off the capsule) of one capsule, rounded like the index."""
    unit, tscale = mapper.index.unit, mapper.index.tscale
    near, far = render(mapper.cam, seg[None], np.array([radius]))
    hit = np.isfinite(near).reshape(-1)
    fq = np.full(hit.shape, -1, dtype=np.int64)
    nq = np.full(hit.shape, -1, dtype=np.int64)
    f = far.reshape(-1)[hit]
    n = near.reshape(-1)[hit]
    fqh = np.minimum(np.ceil(f / unit), 65535).astype(np.int64)
    nqh = np.maximum(np.floor(n / unit), 0).astype(np.int64)
    th = np.minimum(np.ceil((fqh - nqh) / tscale), 255).astype(np.int64)
    fq[hit] = fqh
    nq[hit] = np.maximum(fqh - th * tscale, 0)
    return fq, nq


def bruteforce(mapper: CObstacleMapper, obstacle_depth: NDArray[np.float32]) -> tuple[Bool, Bool]:
    """(occupied, occluded) over the G^3 grid for an obstacle map (inf free, 0 unknown)."""
    tq, uq = mapper.thresholds(obstacle_depth)
    occ_links, grey_links = [], []
    for link in range(mapper.geom.arm.n):
        segs = mapper.geom.link_segments(link)
        r = float(mapper.geom.model_radius[link])
        occ = np.zeros(segs.shape[0], dtype=np.uint8)
        grey = np.zeros(segs.shape[0], dtype=np.uint8)
        for k in range(segs.shape[0]):
            fq, nq = quantised_pose_maps(mapper, segs[k], r)
            eq2 = (fq >= 0) & (fq >= tq)
            inside = eq2 & (nq <= uq)
            occ[k] = inside.any()
            grey[k] = (eq2 & ~inside).any()
        occ_links.append(occ)
        grey_links.append(grey)
    o = mapper.combine(tuple(occ_links))
    g = mapper.combine(tuple(grey_links))
    return o, g & ~o
