"""Brute-force references for tests and benchmarks: eq. 2 evaluated densely, cell by cell.

No index, no tiles, no pruning: for every pose of every link the full depth image of its capsule, with
the same rounding as the index, compared with the obstacle thresholds at every pixel. Slow on purpose.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.perception.mapper import CObstacleMapper
from controller.perception.obstacle_map import ObstacleMap
from controller.perception.raycast import render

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


def bruteforce(mapper: CObstacleMapper, om: ObstacleMap) -> tuple[Bool, Bool]:
    """(seen occupied, occluded) over the G^3 grid for an obstacle map, before the grey policy."""
    tqs, uqs = mapper.thresholds(om)
    occ_links, grey_links = [], []
    for link in range(mapper.geom.arm.n):
        tq, uq = tqs[link], uqs[link]
        unk = om.link_unknown[link].reshape(-1)
        segs = mapper.geom.link_segments(link)
        r = float(mapper.geom.model_radius[link])
        occ = np.zeros(segs.shape[0], dtype=np.uint8)
        grey = np.zeros(segs.shape[0], dtype=np.uint8)
        for k in range(segs.shape[0]):
            fq, nq = quantised_pose_maps(mapper, segs[k], r)
            eq2 = (fq >= 0) & (fq >= tq)
            inside = eq2 & (nq <= uq)
            occ[k] = inside.any()
            grey[k] = (eq2 & ~inside).any() or (unk & (fq >= 0)).any()  # unknown: grey, never occupied
        occ_links.append(occ)
        grey_links.append(grey)
    o = mapper.combine(tuple(occ_links))
    g = mapper.combine(tuple(grey_links))
    return o, g & ~o


def _tile_reduce(a: NDArray[np.int64], width: int, height: int, tile: int, fill: int,
                 fn: Any) -> NDArray[np.int64]:
    th, tw = (height + tile - 1) // tile, (width + tile - 1) // tile
    img = np.full((th * tile, tw * tile), fill, dtype=np.int64)
    img[:height, :width] = a.reshape(height, width)
    return np.asarray(fn(img.reshape(th, tile, tw, tile), axis=(1, 3)).reshape(-1))


class NumpyMarker:
    """The tile scan of ``scan.scan_tiles`` vectorised with numpy (no compiled code), same results.

    Kept to measure what the compiled kernel buys (benchmarks/cobstacle.json, ``numpy_ms``) and as an
    independent implementation for the tests. Per-group tile and entry offsets are computed once.
    """

    def __init__(self, mapper: CObstacleMapper) -> None:
        self.mapper = mapper
        ix = mapper.index
        self.gtile = [np.repeat(np.arange(ix.tiles), np.diff(li.gptr)) for li in ix.links]
        self.gstart = [np.concatenate([[0], np.cumsum(li.gcnt.astype(np.int64))[:-1]]) for li in ix.links]

    def mark(self, tqs: list[NDArray[np.int64]],
             uqs: list[NDArray[np.int64]]) -> tuple[tuple[NDArray[np.uint8], ...], ...]:
        ix = self.mapper.index
        w, h, t = ix.width, ix.height, ix.tile
        big = 1 << 62
        g = ix.grid
        occs: list[NDArray[np.uint8]] = []
        greys: list[NDArray[np.uint8]] = []
        for link, li in enumerate(ix.links):
            tq, uq = tqs[link], uqs[link]
            tmin = _tile_reduce(tq, w, h, t, big, np.min)
            tmax = _tile_reduce(tq, w, h, t, -big, np.max)
            umin = _tile_reduce(uq, w, h, t, big, np.min)
            umax = _tile_reduce(uq, w, h, t, -big, np.max)
            occ = np.zeros((g,) * (link + 1), dtype=np.uint8)
            for k, parent in enumerate(occs):
                occ |= parent.reshape((g,) * (k + 1) + (1,) * (link - k))
            occ = occ.reshape(-1)
            grey = np.zeros(li.poses, dtype=np.uint8)
            live = li.tmaxfar >= tmin
            whole = live & (li.tminfar >= tmax)
            all_occ = whole & (li.tmaxnear <= umin)
            all_grey = whole & ~all_occ & (li.tminnear > umax)
            mixed = live & ~all_occ & ~all_grey
            gt = self.gtile[link]
            occ[li.gcfg[all_occ[gt]]] = 1
            grey[li.gcfg[all_grey[gt]]] = 1
            sel = np.flatnonzero(mixed[gt])
            sel = sel[(li.gfmax[sel] >= tmin[gt[sel]]) & (occ[li.gcfg[sel]] == 0)]
            b = gt[sel]
            suff = li.gfmin[sel] >= tmax[b]
            g_occ = suff & (li.gnmax[sel] <= umin[b])
            g_grey = suff & ~g_occ & (li.gnmin[sel] > umax[b])
            occ[li.gcfg[sel[g_occ]]] = 1
            grey[li.gcfg[sel[g_grey]]] = 1
            und = sel[~g_occ & ~g_grey]
            cnt = li.gcnt[und].astype(np.int64)
            if cnt.size:
                ends = np.cumsum(cnt)
                e = np.repeat(self.gstart[link][und] - (ends - cnt), cnt) + np.arange(int(ends[-1]))
                eg = np.repeat(und, cnt)
                tw = (w + t - 1) // t
                lp = li.epix[e].astype(np.int64)
                bt = gt[eg]
                p = ((bt // tw) * t + lp // t) * w + (bt % tw) * t + lp % t
                f = li.efar[e].astype(np.int64)
                eq2 = f >= tq[p]
                inside = eq2 & (np.maximum(f - li.ethick[e].astype(np.int64) * ix.tscale, 0) <= uq[p])
                occ[li.gcfg[eg[inside]]] = 1
                grey[li.gcfg[eg[eq2 & ~inside]]] = 1
            occs.append(occ)
            greys.append(grey)
        return tuple(occs), tuple(greys)
