"""Self-filter: which depth pixels the arm's own surface explains (docs/perception.md "Self-filter").

Only pixels the arm at the capture-time q explains are removed, and a pixel must earn it:

- inside the physical silhouette (capsules of the real link radius), its depth must lie on the arm: not
  in front of the arm's near surface by more than the noise band, neither alone (5 sigma + 2 counts) nor
  as part of a patch (the mean residual over its 3x3 neighbourhood of silhouette pixels against
  5 sigma / sqrt(n) + 2 counts: a flat thing lying on the arm is found although each pixel is within
  the noise), and not behind its far surface (the background seen past the arm through pose error);
- in the pose-error ring (capsules grown by ``self_filter_pad_m``, outside the physical silhouette) a
  pixel must also be inside the grown capsule's depth interval *and* be connected to accepted silhouette
  pixels through such pixels (edge evidence: an obstacle beside the arm with a gap is not connected);
- a ring pixel that touches a kept obstacle pixel at a similar depth (within pad + noise) is given back
  to the obstacle, repeatedly, so a hand in contact with a link keeps all of its pixels: when something
  touches the arm, the current configuration *is* within eps of it and must stay occupied.

What is still removed is what no single depth camera can tell from the arm: an obstacle smaller than a
3x3 patch lying within the noise band in front of the physical surface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]
Mask = NDArray[np.bool_]
_K3 = np.ones((3, 3), np.uint8)


@dataclass(frozen=True)
class PoseSlack:
    """Where the arm's surface can be, given the uncertainty of the q it was rendered at: link l's every
    point lies within ``reach_m[l]`` of where it is drawn at q (:func:`arm_depth.pose_reach_m`)."""

    rays: NDArray[np.float64]
    """(H, W, 3) the camera's pixel rays (camera-z component 1), world frame."""
    position: NDArray[np.float64]
    """The camera centre."""
    segs: NDArray[np.float64]
    """(n, 2, 3) the links' axes at q."""
    radii: NDArray[np.float64]
    reach_m: NDArray[np.float64]
    """(n,) per link, capped at the pad."""


def arm_pixels(depth: F32, valid: Mask, near0: NDArray[np.float64], far0: NDArray[np.float64],
               nearp: NDArray[np.float64], farp: NDArray[np.float64], *, sigma: float, unit: float, pad_m: float,
               ring_px: int, slack: PoseSlack | None = None) -> Mask:
    """The valid pixels the arm explains. ``near0/far0``: the physical arm rendered at q; ``nearp/farp``:
    grown by the pad (inf / -inf off the arm); ``ring_px``: the pad's width in pixels (rounded up);
    ``slack``: q's uncertainty (a silhouette pixel in front of the drawn surface is the arm only if its
    point is within that link's reach of the drawn capsule: see :func:`within_reach`)."""
    d = np.asarray(depth, dtype=np.float32)
    out = np.zeros(d.shape, dtype=bool)
    foot = np.isfinite(nearp) | np.isfinite(near0)
    rows, cols = np.flatnonzero(foot.any(axis=1)), np.flatnonzero(foot.any(axis=0))
    if rows.size == 0:
        return out
    # work on the footprint's bounding box (plus the 3x3 neighbourhoods): the arm covers a small part of
    # the image and every test below is local
    v0, v1 = max(int(rows[0]) - 2, 0), min(int(rows[-1]) + 3, d.shape[0])
    u0, u1 = max(int(cols[0]) - 2, 0), min(int(cols[-1]) + 3, d.shape[1])
    box = (slice(v0, v1), slice(u0, u1))
    sl = None
    if slack is not None and float(np.max(slack.reach_m, initial=0.0)) > 0.0:
        sl = (slack, np.ascontiguousarray(slack.rays[box]).reshape(-1, 3))
    out[box] = _arm_pixels_box(d[box], valid[box], near0[box], far0[box], nearp[box], farp[box], sigma, unit,
                               pad_m, ring_px, sl)
    return out


def within_reach(points: NDArray[np.float64], segs: NDArray[np.float64], radii: NDArray[np.float64],
                 reach: NDArray[np.float64], tol: float) -> Mask:
    """Which points lie within ``reach[l] + tol`` of link l's capsule surface (or inside it) for some l:
    where the arm at a q within its uncertainty can put its surface. A point farther in front than that is
    not the arm, whatever the uncertainty (3-D distance: in an oblique view a small sideways error of the
    arm is a large depth error along the ray, and the 3-D distance stays the small one)."""
    out = np.zeros(points.shape[0], dtype=bool)
    for k in range(segs.shape[0]):
        a, b = segs[k, 0], segs[k, 1]
        w = b - a
        t = np.clip((points - a) @ w / max(float(w @ w), 1e-18), 0.0, 1.0)
        dist = np.linalg.norm(points - (a + t[:, None] * w), axis=1) - float(radii[k])
        out |= dist <= float(reach[k]) + tol
    return out


def _arm_pixels_box(d: F32, valid: Mask, near0: NDArray[np.float64], far0: NDArray[np.float64],
                    nearp: NDArray[np.float64], farp: NDArray[np.float64], sigma: float, unit: float, pad_m: float,
                    ring_px: int, slack: tuple[PoseSlack, NDArray[np.float64]] | None = None) -> Mask:
    d = np.ascontiguousarray(d)
    valid = np.ascontiguousarray(valid)
    sil = np.isfinite(near0)
    sv = sil & valid
    tol1 = 5.0 * sigma + 2.0 * unit
    with np.errstate(invalid="ignore"):
        resid = np.where(sv, near0 - d, 0.0).astype(np.float32)  # > 0: in front of the arm's surface
        w = sv.astype(np.float32)
        n = cv2.boxFilter(w, -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
        s = cv2.boxFilter(resid, -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
        mean = s / np.maximum(n, 1.0)
        tol_n = 5.0 * sigma / np.sqrt(np.maximum(n, 1.0)) + 2.0 * unit
        front = sv & ((resid > tol1) | ((mean > tol_n) & (resid > 0.0)))
        behind = sv & (d > far0 + tol1)
    if slack is not None and front.any():
        # the arm's surface can be nearer than drawn by what q's uncertainty moves it: a front pixel within
        # that reach of the drawn capsule is explained (a moving arm's edge in an oblique view), one beyond it
        # stays an obstacle
        sl, rays = slack
        idx = np.flatnonzero(front)
        pts = sl.position + rays[idx] * d.reshape(-1)[idx, None].astype(np.float64)
        ok = within_reach(pts, sl.segs, sl.radii, sl.reach_m, tol1)
        if ok.any():
            front = front.copy()
            front.reshape(-1)[idx[ok]] = False
    arm = sv & ~front & ~behind
    if ring_px <= 0 or pad_m <= 0.0:
        return arm
    with np.errstate(invalid="ignore"):
        ring = np.isfinite(nearp) & ~sil & valid & (d >= nearp - tol1) & (d <= farp + tol1)
    if not ring.any():
        return arm
    grown = arm.copy()
    for _ in range(ring_px):  # edge evidence: connected to the accepted silhouette through ring pixels
        nxt = grown | (cv2.dilate(grown.view(np.uint8), _K3).view(bool) & ring)
        if np.array_equal(nxt, grown):
            break
        grown = nxt
    ring_arm = grown & ~arm
    contact = pad_m + tol1
    for _ in range(ring_px + 1):  # give ring pixels touching an obstacle at the same depth back to it
        if not ring_arm.any():
            break
        obst = valid & ~arm & ~ring_arm
        if not obst.any():
            break
        omin = cv2.erode(np.where(obst, d, np.float32(np.inf)).astype(np.float32), _K3,
                         borderType=cv2.BORDER_CONSTANT, borderValue=float("inf"))
        omax = cv2.dilate(np.where(obst, d, np.float32(-np.inf)).astype(np.float32), _K3,
                          borderType=cv2.BORDER_CONSTANT, borderValue=float("-inf"))
        touch = ring_arm & (omin <= d + contact) & (omax >= d - contact)
        if not touch.any():
            break
        ring_arm &= ~touch
    return arm | ring_arm


def ring_width_px(pad_m: float, fx: float, fy: float, nearest_depth_m: float) -> int:
    """The pad's width in pixels at the nearest depth the arm can have, rounded up (the growth steps needed
    to reach every ring pixel from the silhouette)."""
    if pad_m <= 0.0:
        return 0
    return int(math.ceil(pad_m * max(fx, fy) / max(nearest_depth_m, 1e-3)))
