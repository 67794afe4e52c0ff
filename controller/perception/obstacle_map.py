"""From a raw depth frame to the obstacle depth map O that eq. 2 compares with the arm.

Order matters and every step is conservative (it can only add obstacle, never remove one, except the
arm's own pixels):

1. self-filter: pixels inside the arm's footprint at the current q (capsules grown by the pad) whose depth
   lies within the grown capsule's depth range (+ tolerance) are the arm itself -> free. An obstacle in
   front of the arm (a hand between camera and link) is kept.
2. invalid pixels (0): take the nearest (smallest) valid depth within ``fill_px``; none -> unknown.
   Invalid pixels inside the arm's footprint are taken as the arm (free).
3. lateral margin: a min-filter with a disc of radius eps (plus one pixel, for sampling) at the arm's
   depth, so eq. 2 also catches an obstacle beside a link, not only in front of or behind it.

Encoding of the result: +inf free, 0 unknown (grey for every pose), else metres along the optical axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]
Mask = NDArray[np.bool_]


@dataclass(frozen=True)
class ObstacleMap:
    depth: F32
    """O after self-filter, fill and margin (inf free, 0 unknown)."""
    seen: F32
    """O after self-filter and fill only (inf free, 0 unknown): what the distance estimate uses."""
    self_pixels: int
    unknown_pixels: int
    obstacle_pixels: int


def disc_kernel(rx: float, ry: float) -> NDArray[np.uint8]:
    """Elliptical structuring element covering every pixel centre within (rx, ry) pixels."""
    hx, hy = int(np.floor(rx)), int(np.floor(ry))
    yy, xx = np.mgrid[-hy:hy + 1, -hx:hx + 1]
    inside = (xx / max(rx, 1e-9)) ** 2 + (yy / max(ry, 1e-9)) ** 2 <= 1.0 + 1e-9
    return inside.astype(np.uint8)


def self_mask(depth: F32, near: NDArray[np.float64], far: NDArray[np.float64], tol: float) -> Mask:
    """Arm pixels: inside the grown footprint and at the arm's depth (invalid pixels there count too)."""
    foot = np.isfinite(near)
    valid = depth > 0
    with np.errstate(invalid="ignore"):
        at_arm = (depth >= near - tol) & (depth <= far + tol)
    return foot & (at_arm | ~valid)


def build_obstacle_map(depth: F32, self_px: Mask | None, fill_px: int, margin_kernel: NDArray[np.uint8] | None,
                       max_range: float) -> ObstacleMap:
    d = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0) & (d <= max_range)
    free = np.zeros(d.shape, dtype=bool) if self_px is None else self_px
    o = np.where(valid & ~free, d, np.float32(np.inf)).astype(np.float32)
    holes = ~valid & ~free
    n_holes = int(holes.sum())
    if n_holes:
        if fill_px > 0:
            k = np.ones((2 * fill_px + 1, 2 * fill_px + 1), np.uint8)
            filled = cv2.erode(o, k, borderType=cv2.BORDER_CONSTANT, borderValue=float("inf"))
            o[holes] = filled[holes]
        # valid neighbours that are free (arm, or nothing) do not vouch for a hole: no valid obstacle
        # neighbour within reach -> unknown
        still = holes & ~np.isfinite(o)
        o[still] = 0.0
        unknown = int(still.sum())
    else:
        unknown = 0
    seen = o
    if margin_kernel is not None and margin_kernel.size > 1:
        o = np.asarray(cv2.erode(seen, margin_kernel, borderType=cv2.BORDER_CONSTANT, borderValue=float("inf")),
                       dtype=np.float32)
    return ObstacleMap(o, seen, int(free.sum()), unknown, int((np.isfinite(seen) & (seen > 0)).sum()))
