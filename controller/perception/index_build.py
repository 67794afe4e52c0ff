# mypy: disable-error-code="assignment,call-overload"
# (numba kernels: numpy scalar arithmetic that mypy's numpy stubs cannot follow)
"""Compiled kernels that build the per-link tiled index of arm depth maps (numba).

Layout per link, image cut into B x B pixel tiles: for each tile, the link poses whose capsule covers
one of its pixels ("groups", in pose order) with the group's far/near bounds, and after them each
group's pixel entries (pixel within the tile, far depth, thickness). One pass counts, one fills straight
into the final slots (poses are visited in order, so a tile's entries come out grouped by pose), and a
last pass forms the groups, so the peak memory is the index plus one uint32 per entry.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from .raycast import capsule_bbox, capsule_interval


@njit(cache=True)
def count_tiles(pos: NDArray[np.float64], rot: NDArray[np.float64], fx: float, fy: float, cx: float, cy: float,
                width: int, height: int, tile: int, segs: NDArray[np.float64], r: float,
                counts: NDArray[np.int64]) -> tuple[float, float]:
    """Add each pose's pixel hits to ``counts`` (per tile); returns the largest far depth and thickness."""
    tw = (width + tile - 1) // tile
    fmax = 0.0
    tmax = 0.0
    for k in range(segs.shape[0]):
        a = segs[k, 0]
        b = segs[k, 1]
        u0, u1, v0, v1 = capsule_bbox(pos, rot, fx, fy, cx, cy, width, height, a, b, r)
        for v in range(v0, v1):
            yn = (v - cy) / fy
            for u in range(u0, u1):
                xn = (u - cx) / fx
                dx = rot[0, 0] * xn + rot[0, 1] * yn + rot[0, 2]
                dy = rot[1, 0] * xn + rot[1, 1] * yn + rot[1, 2]
                dz = rot[2, 0] * xn + rot[2, 1] * yn + rot[2, 2]
                t0, t1 = capsule_interval(pos[0], pos[1], pos[2], dx, dy, dz, a[0], a[1], a[2], b[0], b[1], b[2], r)
                if t0 <= t1 and t1 > 0.0:
                    counts[(v // tile) * tw + u // tile] += 1
                    fmax = max(fmax, t1)
                    tmax = max(tmax, t1 - max(t0, 0.0))
    return fmax, tmax


@njit(cache=True)
def fill_tiles(pos: NDArray[np.float64], rot: NDArray[np.float64], fx: float, fy: float, cx: float, cy: float,
               width: int, height: int, tile: int, segs: NDArray[np.float64], r: float, first: int,
               cursor: NDArray[np.int64], ecfg: NDArray[np.uint32], epix: NDArray[np.uint8],
               efar: NDArray[np.uint16], ethick: NDArray[np.uint8], unit: float, tscale: int) -> None:
    """Write each hit at its tile's cursor: far rounded up, thickness rounded up (so near rounds down)."""
    tw = (width + tile - 1) // tile
    for k in range(segs.shape[0]):
        a = segs[k, 0]
        b = segs[k, 1]
        u0, u1, v0, v1 = capsule_bbox(pos, rot, fx, fy, cx, cy, width, height, a, b, r)
        for v in range(v0, v1):
            yn = (v - cy) / fy
            for u in range(u0, u1):
                xn = (u - cx) / fx
                dx = rot[0, 0] * xn + rot[0, 1] * yn + rot[0, 2]
                dy = rot[1, 0] * xn + rot[1, 1] * yn + rot[1, 2]
                dz = rot[2, 0] * xn + rot[2, 1] * yn + rot[2, 2]
                t0, t1 = capsule_interval(pos[0], pos[1], pos[2], dx, dy, dz, a[0], a[1], a[2], b[0], b[1], b[2], r)
                if t0 <= t1 and t1 > 0.0:
                    t0 = max(t0, 0.0)
                    bt = (v // tile) * tw + u // tile
                    j = cursor[bt]
                    cursor[bt] = j + 1
                    fq = min(int(math.ceil(t1 / unit)), 65535)
                    nq = max(int(math.floor(t0 / unit)), 0)
                    ecfg[j] = first + k
                    epix[j] = (v % tile) * tile + u % tile
                    efar[j] = fq
                    ethick[j] = min(int(math.ceil((fq - nq) / tscale)), 255)


@njit(cache=True)
def count_groups(eptr: NDArray[np.int64], ecfg: NDArray[np.uint32], gcount: NDArray[np.int64]) -> None:
    for b in range(eptr.shape[0] - 1):
        n = 0
        last = -1
        for j in range(eptr[b], eptr[b + 1]):
            c = np.int64(ecfg[j])
            if c != last:
                n += 1
                last = c
        gcount[b] = n


@njit(cache=True)
def fill_groups(eptr: NDArray[np.int64], ecfg: NDArray[np.uint32], efar: NDArray[np.uint16],
                ethick: NDArray[np.uint8], tscale: int, gptr: NDArray[np.int64], gcfg: NDArray[np.uint32],
                gcnt: NDArray[np.uint8], gfmin: NDArray[np.uint16], gfmax: NDArray[np.uint16],
                gnmin: NDArray[np.uint16], gnmax: NDArray[np.uint16], tmaxfar: NDArray[np.int64],
                tminfar: NDArray[np.int64], tminnear: NDArray[np.int64], tmaxnear: NDArray[np.int64]) -> None:
    """Per (tile, pose) group: entry count and bounds of far and (quantised) near; per tile: the same bounds."""
    for b in range(eptr.shape[0] - 1):
        g = gptr[b] - 1
        last = -1
        tmaxfar[b] = -1
        tminfar[b] = 1 << 40
        tminnear[b] = 1 << 40
        tmaxnear[b] = -1
        for j in range(eptr[b], eptr[b + 1]):
            c = np.int64(ecfg[j])
            f = np.int64(efar[j])
            n = max(f - np.int64(ethick[j]) * tscale, 0)
            if c != last:
                g += 1
                last = c
                gcfg[g] = c
                gcnt[g] = 0
                gfmin[g] = f
                gfmax[g] = f
                gnmin[g] = n
                gnmax[g] = n
            gcnt[g] += 1
            gfmin[g] = min(np.int64(gfmin[g]), f)
            gfmax[g] = max(np.int64(gfmax[g]), f)
            gnmin[g] = min(np.int64(gnmin[g]), n)
            gnmax[g] = max(np.int64(gnmax[g]), n)
            tmaxfar[b] = max(tmaxfar[b], f)
            tminfar[b] = min(tminfar[b], f)
            tminnear[b] = min(tminnear[b], n)
            tmaxnear[b] = max(tmaxnear[b], n)
