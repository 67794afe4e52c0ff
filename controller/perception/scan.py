"""Compiled per-frame kernels: the inverted-index scan of eq. 2 and the distance estimate.

Why compiled: the scan is branchy (skip a tile, skip a pose already occupied, decide a group from its
bounds or look at its pixels) and visits up to millions of groups per frame; vectorised numpy would
evaluate every entry (15 M at 64^3, 160x120) with a temporary each (see docs/perception.md for numbers).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray


@njit(cache=True)
def tile_bounds(tq: NDArray[np.int64], uq: NDArray[np.int64], width: int, height: int, tile: int,
                tmin: NDArray[np.int64], tmax: NDArray[np.int64], umin: NDArray[np.int64],
                umax: NDArray[np.int64]) -> None:
    """Per tile: range of the per-pixel thresholds T and U (over the tile's pixels inside the image)."""
    tw = (width + tile - 1) // tile
    tmin[:] = np.iinfo(np.int64).max
    umin[:] = np.iinfo(np.int64).max
    tmax[:] = np.iinfo(np.int64).min
    umax[:] = np.iinfo(np.int64).min
    for v in range(height):
        row = (v // tile) * tw
        for u in range(width):
            b = row + u // tile
            p = v * width + u
            t = tq[p]
            w = uq[p]
            tmin[b] = min(tmin[b], t)
            tmax[b] = max(tmax[b], t)
            umin[b] = min(umin[b], w)
            umax[b] = max(umax[b], w)


@njit(cache=True)
def scan_tiles(eptr: NDArray[np.int64], epix: NDArray[np.uint8], efar: NDArray[np.uint16],
               ethick: NDArray[np.uint8], gptr: NDArray[np.int64], gcfg: NDArray[np.uint32],
               gcnt: NDArray[np.uint8], gfmin: NDArray[np.uint16], gfmax: NDArray[np.uint16],
               gnmin: NDArray[np.uint16], gnmax: NDArray[np.uint16], tmaxfar: NDArray[np.int64], tscale: int,
               tile: int, width: int, tq: NDArray[np.int64], uq: NDArray[np.int64], tmin: NDArray[np.int64],
               tmax: NDArray[np.int64], umin: NDArray[np.int64], umax: NDArray[np.int64],
               occ: NDArray[np.uint8], grey: NDArray[np.uint8]) -> int:
    """Mark the link poses that satisfy eq. 2 (far >= T) somewhere: occupied if also near <= U, else grey.

    A tile whose deepest arm entry is shallower than all its T is skipped; a pose already occupied (the
    caller pre-sets poses whose coarser links are occupied) is skipped; a group inside a tile whose thresholds
    it clears (or fails) as a whole is decided from its bounds; only the rest looks at pixels.
    Returns the number of groups that needed a decision.
    """
    tw = (width + tile - 1) // tile
    decided = 0
    for b in range(eptr.shape[0] - 1):
        t_lo = tmin[b]
        if tmaxfar[b] < t_lo:
            continue
        t_hi = tmax[b]
        u_lo = umin[b]
        u_hi = umax[b]
        bx = (b % tw) * tile
        by = (b // tw) * tile
        j = eptr[b]
        for g in range(gptr[b], gptr[b + 1]):
            cnt = np.int64(gcnt[g])
            c = np.int64(gcfg[g])
            if occ[c] or np.int64(gfmax[g]) < t_lo:
                j += cnt
                continue
            decided += 1
            if np.int64(gfmin[g]) >= t_hi:
                if np.int64(gnmax[g]) <= u_lo:
                    occ[c] = 1
                    j += cnt
                    continue
                if np.int64(gnmin[g]) > u_hi:
                    grey[c] = 1
                    j += cnt
                    continue
            for k in range(j, j + cnt):
                lp = np.int64(epix[k])
                p = (by + lp // tile) * width + bx + lp % tile
                f = np.int64(efar[k])
                if f >= tq[p]:
                    if max(f - np.int64(ethick[k]) * tscale, 0) <= uq[p]:
                        occ[c] = 1
                        break
                    grey[c] = 1
            j += cnt
    return decided


@njit(cache=True)
def min_distance(points: NDArray[np.float64], segs: NDArray[np.float64], radii: NDArray[np.float64]) -> float:
    """Smallest distance from any point to any capsule surface (negative inside); inf for no points."""
    best = np.inf
    for k in range(segs.shape[0]):
        ax, ay, az = segs[k, 0, 0], segs[k, 0, 1], segs[k, 0, 2]
        wx, wy, wz = segs[k, 1, 0] - ax, segs[k, 1, 1] - ay, segs[k, 1, 2] - az
        ww = max(wx * wx + wy * wy + wz * wz, 1e-18)
        r = radii[k]
        for i in range(points.shape[0]):
            px, py, pz = points[i, 0] - ax, points[i, 1] - ay, points[i, 2] - az
            s = min(max((px * wx + py * wy + pz * wz) / ww, 0.0), 1.0)
            dx, dy, dz = px - s * wx, py - s * wy, pz - s * wz
            d = math.sqrt(dx * dx + dy * dy + dz * dz) - r
            if d < best:
                best = d
    return best


@njit(cache=True)
def min_distance_pixels(depth: NDArray[np.float32], rays: NDArray[np.float64], pos: NDArray[np.float64],
                        segs: NDArray[np.float64], radii: NDArray[np.float64]) -> float:
    """Smallest distance from the back-projected obstacle pixels (finite, > 0) to the capsules' surfaces."""
    best = np.inf
    for p in range(depth.shape[0]):
        d = np.float64(depth[p])
        if not (d > 0.0 and d < np.inf):
            continue
        x = pos[0] + rays[p, 0] * d
        y = pos[1] + rays[p, 1] * d
        z = pos[2] + rays[p, 2] * d
        for k in range(segs.shape[0]):
            ax, ay, az = segs[k, 0, 0], segs[k, 0, 1], segs[k, 0, 2]
            wx, wy, wz = segs[k, 1, 0] - ax, segs[k, 1, 1] - ay, segs[k, 1, 2] - az
            ww = max(wx * wx + wy * wy + wz * wz, 1e-18)
            px, py, pz = x - ax, y - ay, z - az
            s = min(max((px * wx + py * wy + pz * wz) / ww, 0.0), 1.0)
            dx, dy, dz = px - s * wx, py - s * wy, pz - s * wz
            dist = math.sqrt(dx * dx + dy * dy + dz * dz) - radii[k]
            if dist < best:
                best = dist
    return best
