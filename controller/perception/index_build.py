# mypy: disable-error-code="assignment,call-overload"
# (numba kernels: numpy scalar arithmetic that mypy's numpy stubs cannot follow)
"""Compiled kernels that build the per-link tiled index of arm depth maps (numba).

Layout per link, image cut into B x B pixel tiles: for each tile, the link poses whose capsule covers
one of its pixels ("groups", in pose order) with the group's far/near bounds, and each group's pixel
entries (pixel within the tile, far depth, thickness). One pass counts entries and groups per tile, one
fills straight into the final slots: poses are visited in order, so a tile's entries come out grouped by
pose and a new group starts whenever a tile sees a new pose. The peak memory is the index itself.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from controller.perception.raycast import capsule_bbox, capsule_interval, pixel_ray


@njit(cache=True, nogil=True)
def count_tiles(pos: NDArray[np.float64], rot: NDArray[np.float64], fx: float, fy: float, cx: float, cy: float,
                width: int, height: int, tile: int, segs: NDArray[np.float64], r: float, first: int,
                counts: NDArray[np.int64], gcounts: NDArray[np.int64], last: NDArray[np.int64]) -> tuple[float, float]:
    """Add each pose's hits to ``counts`` and its first hit per tile to ``gcounts``; returns the largest far
    depth and thickness. ``last`` (per tile, the last pose counted) carries over between chunks."""
    tw = (width + tile - 1) // tile
    fmax = 0.0
    tmax = 0.0
    for k in range(segs.shape[0]):
        a = segs[k, 0]
        b = segs[k, 1]
        c = first + k
        u0, u1, v0, v1 = capsule_bbox(pos, rot, fx, fy, cx, cy, width, height, a, b, r)
        for v in range(v0, v1):
            for u in range(u0, u1):
                dx, dy, dz = pixel_ray(rot, fx, fy, cx, cy, u, v)
                t0, t1 = capsule_interval(pos[0], pos[1], pos[2], dx, dy, dz, a[0], a[1], a[2], b[0], b[1], b[2], r)
                if t0 <= t1 and t1 > 0.0:
                    bt = (v // tile) * tw + u // tile
                    counts[bt] += 1
                    if last[bt] != c:
                        last[bt] = c
                        gcounts[bt] += 1
                    fmax = max(fmax, t1)
                    tmax = max(tmax, t1 - max(t0, 0.0))
    return fmax, tmax


@njit(cache=True, nogil=True)
def fill_tiles(pos: NDArray[np.float64], rot: NDArray[np.float64], fx: float, fy: float, cx: float, cy: float,
               width: int, height: int, tile: int, segs: NDArray[np.float64], r: float, first: int,
               cursor: NDArray[np.int64], gcursor: NDArray[np.int64], last: NDArray[np.int64],
               epix: NDArray[np.uint8], efar: NDArray[np.uint16], ethick: NDArray[np.uint8],
               gcfg: NDArray[np.uint32], gcnt: NDArray[np.uint8], gfmin: NDArray[np.uint16],
               gfmax: NDArray[np.uint16], gnmin: NDArray[np.uint16], gnmax: NDArray[np.uint16],
               tmaxfar: NDArray[np.int64], tminfar: NDArray[np.int64], tminnear: NDArray[np.int64],
               tmaxnear: NDArray[np.int64], unit: float, tscale: int) -> None:
    """Write each hit at its tile's cursor (far rounded up, thickness rounded up so near rounds down) and
    keep its (tile, pose) group's and tile's bounds. ``gcursor`` points one past the tile's last group."""
    tw = (width + tile - 1) // tile
    for k in range(segs.shape[0]):
        a = segs[k, 0]
        b = segs[k, 1]
        c = first + k
        u0, u1, v0, v1 = capsule_bbox(pos, rot, fx, fy, cx, cy, width, height, a, b, r)
        for v in range(v0, v1):
            for u in range(u0, u1):
                dx, dy, dz = pixel_ray(rot, fx, fy, cx, cy, u, v)
                t0, t1 = capsule_interval(pos[0], pos[1], pos[2], dx, dy, dz, a[0], a[1], a[2], b[0], b[1], b[2], r)
                if t0 <= t1 and t1 > 0.0:
                    t0 = max(t0, 0.0)
                    bt = (v // tile) * tw + u // tile
                    j = cursor[bt]
                    cursor[bt] = j + 1
                    fq = min(int(math.ceil(t1 / unit)), 65535)
                    nq = max(int(math.floor(t0 / unit)), 0)
                    th = min(int(math.ceil((fq - nq) / tscale)), 255)
                    epix[j] = (v % tile) * tile + u % tile
                    efar[j] = fq
                    ethick[j] = th
                    n = max(fq - th * tscale, 0)
                    if last[bt] != c:
                        last[bt] = c
                        g = gcursor[bt]
                        gcursor[bt] = g + 1
                        gcfg[g] = c
                        gcnt[g] = 0
                        gfmin[g] = fq
                        gfmax[g] = fq
                        gnmin[g] = n
                        gnmax[g] = n
                    g = gcursor[bt] - 1
                    gcnt[g] += 1
                    gfmin[g] = min(np.int64(gfmin[g]), fq)
                    gfmax[g] = max(np.int64(gfmax[g]), fq)
                    gnmin[g] = min(np.int64(gnmin[g]), n)
                    gnmax[g] = max(np.int64(gnmax[g]), n)
                    tmaxfar[bt] = max(tmaxfar[bt], fq)
                    tminfar[bt] = min(tminfar[bt], fq)
                    tminnear[bt] = min(tminnear[bt], n)
                    tmaxnear[bt] = max(tmaxnear[bt], n)
