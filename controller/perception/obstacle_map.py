"""From a raw depth frame to the per-link obstacle maps O that eq. 2 compares with the arm.

Every step can only add obstacle, never remove one, except the arm's own pixels (docs/perception.md):

1. self-filter (``selffilter.arm_pixels``): only pixels the arm's surface at the current q explains by
   depth and edge evidence are free; an obstacle in front of or in contact with the arm is kept.
2. invalid pixels (0): a small hole (its bounding box within (2 fill_px + 1)^2 pixels: an isolated dropout)
   takes the *nearest* (smallest) obstacle depth within ``fill_px`` — an obstacle larger than the hole shows
   at its border — or is the arm when only arm pixels border it. Any larger hole (the rim or face of a dark
   object, out of range) is **unknown**: never filled from a neighbour, which may be the background behind.
3. lateral margin, per link: a min-filter of the seen obstacle depths with a disc of radius eps_l (eps plus
   the cell's own extent for that link, see ``arm_depth.cell_extent_m``) at the arm's nearest depth plus
   1.5 px for sampling; unknown pixels are spread by the same disc *separately*, so an unknown neighbour
   never replaces a seen obstacle's depth (it adds "grey for every pose" on top of it).

Encoding: ``links[l]`` metres along the optical axis, +inf where no obstacle is within the margin;
``link_unknown[l]`` True where an unknown pixel is within it. ``seen``: after steps 1-2 (inf free, 0 unknown).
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
    seen: F32
    """O after self-filter and fill only (inf free, 0 unknown): what the distance estimate uses."""
    links: tuple[F32, ...]
    """Per link: seen obstacle depth min-filtered with that link's margin disc (inf: none)."""
    link_unknown: tuple[Mask, ...]
    """Per link: an unknown pixel within that link's margin."""
    self_pixels: int
    unknown_pixels: int
    obstacle_pixels: int
    arm: Mask | None = None
    """The pixels the self-filter removed (None: no q)."""


def disc_kernel(rx: float, ry: float) -> NDArray[np.uint8]:
    """Elliptical structuring element covering every pixel centre within (rx, ry) pixels."""
    hx, hy = int(np.floor(rx)), int(np.floor(ry))
    yy, xx = np.mgrid[-hy:hy + 1, -hx:hx + 1]
    inside = (xx / max(rx, 1e-9)) ** 2 + (yy / max(ry, 1e-9)) ** 2 <= 1.0 + 1e-9
    return inside.astype(np.uint8)


def valid_mask(depth: F32, max_range: float) -> Mask:
    d = np.asarray(depth, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        return np.asarray(np.isfinite(d) & (d > 0) & (d <= max_range))


def fill_small_holes(o: F32, holes: Mask, arm: Mask, fill_px: int) -> tuple[F32, Mask]:
    """Fill isolated dropouts in place from the nearest obstacle neighbour; return (o, unknown mask)."""
    if not holes.any():
        return o, holes
    unknown = holes.copy()
    if fill_px <= 0:
        o[unknown] = 0.0
        return o, unknown
    _n, lab_, st, _c = cv2.connectedComponentsWithStats(holes.view(np.uint8), connectivity=8)
    lab = np.asarray(lab_, dtype=np.int32)  # OpenCV 5's stubs type the labels as Mat | any numeric array
    side = 2 * fill_px + 1
    small_id = (st[:, cv2.CC_STAT_WIDTH] <= side) & (st[:, cv2.CC_STAT_HEIGHT] <= side)
    small_id[0] = False
    small = small_id[lab] & holes
    if small.any():
        k = np.ones((side, side), np.uint8)
        nb = cv2.erode(o, k, borderType=cv2.BORDER_CONSTANT, borderValue=float("inf"))
        got = small & np.isfinite(nb)
        o[got] = nb[got]
        armish = small & ~got & cv2.dilate(arm.view(np.uint8), k).view(bool)
        unknown = holes & ~got & ~armish
    o[unknown] = 0.0
    return o, unknown


def build_obstacle_map(depth: F32, arm: Mask | None, fill_px: int, kernels: tuple[NDArray[np.uint8], ...],
                       max_range: float, arm_back: NDArray[np.float64] | None = None) -> ObstacleMap:
    """``kernels``: per link the *step* disc that grows the previous link's margin into this one's.
    ``arm_back``: per pixel, the deepest a return on the arm's silhouette can be (far + tolerance; -inf off
    the arm). A dropout there that its neighbours would fill with something behind the arm is the arm: the
    ray stops at the arm or in front of it."""
    d = np.asarray(depth, dtype=np.float32)
    valid = valid_mask(d, max_range)
    own = np.zeros(d.shape, dtype=bool) if arm is None else arm & valid
    o = np.where(valid & ~own, d, np.float32(np.inf)).astype(np.float32)
    holes = ~valid
    o, unknown = fill_small_holes(o, holes, own, fill_px)
    if arm_back is not None:
        with np.errstate(invalid="ignore"):
            behind = holes & ~unknown & np.isfinite(o) & (o > arm_back) & np.isfinite(arm_back)
        if behind.any():
            o[behind] = np.inf
            own = own | behind
    seen = o
    obst = np.where(unknown, np.float32(np.inf), seen).astype(np.float32)
    links: list[F32] = []
    unk: list[Mask] = []
    any_unknown = bool(unknown.any())
    cur, cur_u = obst, unknown
    for k in kernels:  # incremental: each link's margin is the previous link's grown by its step kernel
        if k.size > 1:
            cur = np.asarray(cv2.erode(cur, k, borderType=cv2.BORDER_CONSTANT, borderValue=float("inf")),
                             dtype=np.float32)
            if any_unknown:
                cur_u = cv2.dilate(cur_u.view(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0).view(bool)
        links.append(cur)
        unk.append(cur_u)
    return ObstacleMap(seen, tuple(links), tuple(unk), int(own.sum()), int(unknown.sum()),
                       int((np.isfinite(seen) & (seen > 0)).sum()), None if arm is None else own)
