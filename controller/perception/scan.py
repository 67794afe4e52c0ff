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


@njit(cache=True, nogil=True)
def thresholds(o: NDArray[np.float32], eps: float, tau: float, unit: float, tq: NDArray[np.int64],
               uq: NDArray[np.int64]) -> None:
    """Per pixel, in far counts: eq. 2 holds where far >= tq; the arm is inside the obstacle where near <= uq.

    Free pixels (inf) can never satisfy eq. 2; unknown ones (0) satisfy it for every pose, as grey.
    """
    for p in range(o.shape[0]):
        d = np.float64(o[p])
        if d == 0.0:
            tq[p] = -1
            uq[p] = -(1 << 40)
        elif d < np.inf:
            tq[p] = np.int64(math.ceil((d - eps) / unit))
            uq[p] = np.int64(math.floor((d + tau) / unit))
        else:
            tq[p] = 1 << 40
            uq[p] = -(1 << 40)


@njit(cache=True, nogil=True)
def tile_bounds(tq: NDArray[np.int64], uq: NDArray[np.int64], width: int, height: int, tile: int,
                tmin: NDArray[np.int64], tmax: NDArray[np.int64], umin: NDArray[np.int64],
                umax: NDArray[np.int64]) -> None:
    """Per tile: range of the per-pixel thresholds T and U (over the tile's pixels inside the image)."""
    tw = (width + tile - 1) // tile
    th = (height + tile - 1) // tile
    big = np.iinfo(np.int64).max
    for ty in range(th):
        v0 = ty * tile
        v1 = min(v0 + tile, height)
        for tx in range(tw):
            u0 = tx * tile
            u1 = min(u0 + tile, width)
            t_lo, t_hi, u_lo, u_hi = big, -big, big, -big
            for v in range(v0, v1):
                row = v * width
                for u in range(u0, u1):
                    t = tq[row + u]
                    w = uq[row + u]
                    t_lo = min(t_lo, t)
                    t_hi = max(t_hi, t)
                    u_lo = min(u_lo, w)
                    u_hi = max(u_hi, w)
            b = ty * tw + tx
            tmin[b] = t_lo
            tmax[b] = t_hi
            umin[b] = u_lo
            umax[b] = u_hi


@njit(cache=True, nogil=True)
def scan_tiles(eptr: NDArray[np.int64], epix: NDArray[np.uint8], efar: NDArray[np.uint16],
               ethick: NDArray[np.uint8], gptr: NDArray[np.int64], gcfg: NDArray[np.uint32],
               gcnt: NDArray[np.uint8], gfmin: NDArray[np.uint16], gfmax: NDArray[np.uint16],
               gnmin: NDArray[np.uint16], gnmax: NDArray[np.uint16], tmaxfar: NDArray[np.int64],
               tminfar: NDArray[np.int64], tminnear: NDArray[np.int64], tmaxnear: NDArray[np.int64], tscale: int,
               tile: int, width: int, tq: NDArray[np.int64], uq: NDArray[np.int64], tmin: NDArray[np.int64],
               tmax: NDArray[np.int64], umin: NDArray[np.int64], umax: NDArray[np.int64],
               occ: NDArray[np.uint8], grey: NDArray[np.uint8]) -> int:
    """Mark the link poses that satisfy eq. 2 (far >= T) somewhere: occupied if also near <= U, else grey.

    A tile whose deepest arm entry is shallower than all its T is skipped; a tile whose entries all clear
    (or all fail) its thresholds is decided for all its poses at once, first; then, in the other tiles, a
    pose already occupied (the caller pre-sets poses whose coarser links are occupied) is skipped, a group
    that clears its tile's thresholds as a whole is decided from its bounds, and only the rest looks at
    pixels.
    Returns the number of groups that needed a decision.
    """
    tw = (width + tile - 1) // tile
    shift = 0
    while (1 << shift) < tile:
        shift += 1
    mask = tile - 1  # tiles are powers of two: pixel-in-tile -> (row, col) by shift and mask, not division
    decided = 0
    rest = np.empty(eptr.shape[0] - 1, dtype=np.int64)
    nrest = 0
    # pass 1: tiles decided as a whole (cheap, and they occupy many poses the second pass then skips)
    for b in range(eptr.shape[0] - 1):
        t_lo = tmin[b]
        if tmaxfar[b] < t_lo:
            continue
        if tminfar[b] >= tmax[b]:  # every entry of the tile satisfies eq. 2 at every pixel
            if tmaxnear[b] <= umin[b]:  # ... and is inside the obstacle slab: all poses occupied
                for g in range(gptr[b], gptr[b + 1]):
                    occ[gcfg[g]] = 1
                decided += gptr[b + 1] - gptr[b]
                continue
            if tminnear[b] > umax[b]:  # ... and is behind it: all poses grey
                for g in range(gptr[b], gptr[b + 1]):
                    grey[gcfg[g]] = 1
                decided += gptr[b + 1] - gptr[b]
                continue
        rest[nrest] = b
        nrest += 1
    # pass 2: the mixed tiles, pose by pose, pixel by pixel where the bounds do not decide
    for i in range(nrest):
        b = rest[i]
        t_lo = tmin[b]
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
                p = (by + (lp >> shift)) * width + bx + (lp & mask)
                f = np.int64(efar[k])
                if f >= tq[p]:
                    if max(f - np.int64(ethick[k]) * tscale, 0) <= uq[p]:
                        occ[c] = 1
                        break
                    grey[c] = 1
            j += cnt
    return decided


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True, inline="always")
def capsules_box(segs: NDArray[np.float64], radii: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                                                                                 NDArray[np.float64]]:
    """The axis-aligned box around capsules (segments ``segs[k]`` = (a, b), radii): its distance to a point
    bounds the point's distance to every capsule surface from below, so a scan can skip points beyond it."""
    lo = np.empty(3)
    hi = np.empty(3)
    rmax = 0.0
    for k in range(segs.shape[0]):
        rmax = max(rmax, radii[k])
    for j in range(3):
        lo[j] = min(segs[:, 0, j].min(), segs[:, 1, j].min()) - rmax
        hi[j] = max(segs[:, 0, j].max(), segs[:, 1, j].max()) + rmax
    return lo, hi


@njit(cache=True, nogil=True, inline="always")
def segment_dist2(x: float, y: float, z: float, segs: NDArray[np.float64], k: int) -> float:
    """Squared distance from the point (x, y, z) to segment ``segs[k]`` (a capsule's axis)."""
    ax, ay, az = segs[k, 0, 0], segs[k, 0, 1], segs[k, 0, 2]
    wx, wy, wz = segs[k, 1, 0] - ax, segs[k, 1, 1] - ay, segs[k, 1, 2] - az
    ww = max(wx * wx + wy * wy + wz * wz, 1e-18)
    px, py, pz = x - ax, y - ay, z - az
    s = min(max((px * wx + py * wy + pz * wz) / ww, 0.0), 1.0)
    dx, dy, dz = px - s * wx, py - s * wy, pz - s * wz
    return float(dx * dx + dy * dy + dz * dz)


@njit(cache=True, nogil=True)
def min_distance_pixels(depth: NDArray[np.float32], rays: NDArray[np.float64], pos: NDArray[np.float64],
                        segs: NDArray[np.float64], radii: NDArray[np.float64]) -> float:
    """Smallest distance from the back-projected obstacle pixels (finite, > 0) to the capsules' surfaces."""
    best = np.inf
    n = segs.shape[0]
    lo, hi = capsules_box(segs, radii)
    for p in range(depth.shape[0]):
        d = np.float64(depth[p])
        if not (d > 0.0 and d < np.inf):
            continue
        x = pos[0] + rays[p, 0] * d
        y = pos[1] + rays[p, 1] * d
        z = pos[2] + rays[p, 2] * d
        # distance to the arm's bounding box bounds the distance to its surface from below
        bx = max(lo[0] - x, 0.0, x - hi[0])
        by = max(lo[1] - y, 0.0, y - hi[1])
        bz = max(lo[2] - z, 0.0, z - hi[2])
        if bx * bx + by * by + bz * bz >= best * best and best > 0.0:
            continue
        for k in range(n):
            d2 = segment_dist2(x, y, z, segs, k)
            lim = best + radii[k]
            if lim > 0.0 and d2 >= lim * lim:  # no sqrt unless it can improve
                continue
            dist = math.sqrt(d2) - radii[k]
            if dist < best:
                best = dist
    return best
