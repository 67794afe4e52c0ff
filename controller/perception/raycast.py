"""Compiled ray casting of capsules through a pinhole camera (numba).

Why compiled: the precompute renders every link configuration (G + G^2 + G^3 capsules, 266k at 64^3)
restricted to its image bounding box; numpy would need one temporary per pixel per capsule. The kernels
here are also used to render the arm at the current q every frame (self-filter) and by the brute-force
reference, so every path agrees on which pixel ray hits which capsule.

Capsules are (a, b, r): the segment a-b in world coordinates swept by a ball of radius r. A ray is
o + t d with d's camera-z component 1, so t is the depth along the optical axis.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from controller.perception.camera_model import PinholeCamera

INF = np.inf


@njit(cache=True, nogil=True, inline="always")
def _sphere(ox: float, oy: float, oz: float, dx: float, dy: float, dz: float, cx: float, cy: float, cz: float,
            r: float, dd: float) -> tuple[float, float]:
    px, py, pz = ox - cx, oy - cy, oz - cz
    b = px * dx + py * dy + pz * dz
    c = px * px + py * py + pz * pz - r * r
    h = b * b - dd * c
    if h < 0.0:
        return INF, -INF
    s = math.sqrt(h)
    return (-b - s) / dd, (-b + s) / dd


@njit(cache=True, nogil=True)
def capsule_interval(ox: float, oy: float, oz: float, dx: float, dy: float, dz: float,
                     ax: float, ay: float, az: float, bx: float, by: float, bz: float,
                     r: float) -> tuple[float, float]:
    """Entry and exit ray parameters of a capsule; (inf, -inf) when the ray misses it."""
    dd = dx * dx + dy * dy + dz * dz
    t0, t1 = _sphere(ox, oy, oz, dx, dy, dz, ax, ay, az, r, dd)
    s0, s1 = _sphere(ox, oy, oz, dx, dy, dz, bx, by, bz, r, dd)
    t0 = min(t0, s0)
    t1 = max(t1, s1)
    # finite cylinder: infinite cylinder interval intersected with the slab 0 <= (p - a).ba <= |ba|^2
    wx, wy, wz = bx - ax, by - ay, bz - az
    ww = wx * wx + wy * wy + wz * wz
    if ww > 0.0:
        qx, qy, qz = ox - ax, oy - ay, oz - az
        wd = wx * dx + wy * dy + wz * dz
        wq = wx * qx + wy * qy + wz * qz
        dq = dx * qx + dy * qy + dz * qz
        qq = qx * qx + qy * qy + qz * qz
        a = ww * dd - wd * wd
        b = ww * dq - wq * wd
        c = ww * qq - wq * wq - r * r * ww
        if a > 1e-12 * ww * dd:
            h = b * b - a * c
            if h >= 0.0:
                s = math.sqrt(h)
                c0 = (-b - s) / a
                c1 = (-b + s) / a
                if abs(wd) > 1e-15:
                    l0 = (0.0 - wq) / wd
                    l1 = (ww - wq) / wd
                    if l0 > l1:
                        l0, l1 = l1, l0
                    c0 = max(c0, l0)
                    c1 = min(c1, l1)
                elif wq < 0.0 or wq > ww:
                    c0, c1 = INF, -INF
                if c0 <= c1:
                    t0 = min(t0, c0)
                    t1 = max(t1, c1)
    return t0, t1


@njit(cache=True, nogil=True)
def capsule_bbox(pos: NDArray[np.float64], rot: NDArray[np.float64], fx: float, fy: float, cx: float, cy: float,
                 width: int, height: int, a: NDArray[np.float64], b: NDArray[np.float64],
                 r: float) -> tuple[int, int, int, int]:
    """Pixel box (u0, u1, v0, v1), half-open, that contains the capsule's image; empty when off-screen."""
    umin, umax, vmin, vmax = INF, -INF, INF, -INF
    for k in range(8):
        px = (min(a[0], b[0]) - r) if (k & 1) == 0 else (max(a[0], b[0]) + r)
        py = (min(a[1], b[1]) - r) if (k & 2) == 0 else (max(a[1], b[1]) + r)
        pz = (min(a[2], b[2]) - r) if (k & 4) == 0 else (max(a[2], b[2]) + r)
        qx, qy, qz = px - pos[0], py - pos[1], pz - pos[2]
        xc = rot[0, 0] * qx + rot[1, 0] * qy + rot[2, 0] * qz
        yc = rot[0, 1] * qx + rot[1, 1] * qy + rot[2, 1] * qz
        zc = rot[0, 2] * qx + rot[1, 2] * qy + rot[2, 2] * qz
        if zc <= 1e-6:  # behind the camera: be safe and scan the whole image
            return 0, width, 0, height
        u = fx * xc / zc + cx
        v = fy * yc / zc + cy
        umin, umax = min(umin, u), max(umax, u)
        vmin, vmax = min(vmin, v), max(vmax, v)
    u0 = max(0, int(math.floor(umin)))
    u1 = min(width, int(math.floor(umax)) + 1)
    v0 = max(0, int(math.floor(vmin)))
    v1 = min(height, int(math.floor(vmax)) + 1)
    if u0 >= u1 or v0 >= v1:
        return 0, 0, 0, 0
    return u0, u1, v0, v1


@njit(cache=True, nogil=True, inline="always")
def pixel_ray(rot: NDArray[np.float64], fx: float, fy: float, cx: float, cy: float, u: int,
              v: int) -> tuple[float, float, float]:
    """World direction of pixel (u, v)'s ray, scaled so its optical-axis component is 1 (t = depth)."""
    xn = (u - cx) / fx
    yn = (v - cy) / fy
    return (rot[0, 0] * xn + rot[0, 1] * yn + rot[0, 2], rot[1, 0] * xn + rot[1, 1] * yn + rot[1, 2],
            rot[2, 0] * xn + rot[2, 1] * yn + rot[2, 2])


@njit(cache=True, nogil=True)
def render_capsules(pos: NDArray[np.float64], rot: NDArray[np.float64], fx: float, fy: float, cx: float, cy: float,
                    width: int, height: int, segs: NDArray[np.float64], radii: NDArray[np.float64],
                    near: NDArray[np.float64], far: NDArray[np.float64]) -> None:
    """Accumulate min-entry / max-exit depth of capsules ``segs[k] = (a, b)`` into ``near``/``far`` (H, W)."""
    for k in range(segs.shape[0]):
        a = segs[k, 0]
        b = segs[k, 1]
        u0, u1, v0, v1 = capsule_bbox(pos, rot, fx, fy, cx, cy, width, height, a, b, radii[k])
        for v in range(v0, v1):
            for u in range(u0, u1):
                dx, dy, dz = pixel_ray(rot, fx, fy, cx, cy, u, v)
                t0, t1 = capsule_interval(pos[0], pos[1], pos[2], dx, dy, dz,
                                          a[0], a[1], a[2], b[0], b[1], b[2], radii[k])
                if t0 <= t1 and t1 > 0.0:
                    t0 = max(t0, 0.0)
                    if t0 < near[v, u]:
                        near[v, u] = t0
                    if t1 > far[v, u]:
                        far[v, u] = t1


def render(cam: PinholeCamera, segs: NDArray[np.float64],
           radii: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Near and far depth maps (H, W) of capsules; +inf / -inf where no capsule is hit."""
    near = np.full((cam.height, cam.width), np.inf)
    far = np.full((cam.height, cam.width), -np.inf)
    render_capsules(cam.position, cam.rotation, cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height,
                    np.ascontiguousarray(segs, dtype=np.float64).reshape(-1, 2, 3),
                    np.ascontiguousarray(radii, dtype=np.float64).reshape(-1), near, far)
    return near, far
