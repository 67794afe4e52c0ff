"""The arm as capsules seen by the camera: per-link poses over the C-space grid, and renders at one q.

Per-link decomposition (docs/design.md#perception): link 1's pose depends on q1 only, link 2's on (q1, q2), link 3's on
(q1, q2, q3), so link l has G^l grid poses and the flat index of link 3's poses is the flat index of the
G^3 grid. A configuration collides if any of its links does.

The model capsules are the physical links (radius = half the link width, optionally padded). The lateral
part of the safety margin is applied to the obstacle image instead (a min-filter, see ``obstacle_map``):
growing every one of the 266k link poses would triple the index for the same effect.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.control.arm_model import ArmModel
from controller.perception.camera_model import PinholeCamera
from controller.perception.cobstacle import grid_axes
from controller.perception.raycast import render

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ArmGeometry:
    arm: ArmModel
    grid: int
    axes: tuple[FloatArray, ...]
    model_radius: FloatArray
    """Per-link capsule radius used for eq. 2."""

    @classmethod
    def build(cls, arm: ArmModel, grid: int, pad: float = 0.0) -> ArmGeometry:
        return cls(arm, grid, grid_axes(arm.limits, grid), arm.widths / 2.0 + pad)

    def key(self) -> tuple[float, ...]:
        a = self.arm
        return (self.grid, *a.lengths.tolist(), *a.widths.tolist(), *a.base.tolist(), *a.limits.tolist(),
                *self.model_radius.round(9).tolist())

    def link_segments(self, link: int) -> FloatArray:
        """(G^(link+1), 2, 3) world segments of link ``link`` (0-based) over its grid poses, C order."""
        mesh = np.meshgrid(*self.axes[: link + 1], indexing="ij")
        qs = np.stack([m.ravel() for m in mesh], axis=1)
        theta = np.cumsum(qs, axis=1)
        steps = self.arm.lengths[: link + 1] * np.stack([-np.sin(theta), np.cos(theta)], axis=-1).transpose(0, 2, 1)
        ends = self.arm.base[None, :] + np.cumsum(steps, axis=2).transpose(0, 2, 1)  # (N, link+1, 2)
        start = self.arm.base[None, :] if link == 0 else ends[:, link - 1]
        start = np.broadcast_to(start, (qs.shape[0], 2))
        seg = np.zeros((qs.shape[0], 2, 3))
        seg[:, 0, :2] = start
        seg[:, 1, :2] = ends[:, link]
        return seg


def link_margins_m(geom: ArmGeometry, eps_m: float) -> tuple[float, ...]:
    """Per link, eq. 2's margin: eps widened by how far the link moves within one cell (``cell_extent_m``), so
    that a cell-centre test covers the whole cell."""
    return tuple(float(eps_m + e) for e in cell_extent_m(geom.arm, geom.axes))


def poses_in_view(geom: ArmGeometry, cam: PinholeCamera, margin_m: Sequence[float]) -> NDArray[np.bool_]:
    """(G,)*n: cells whose every link — its capsule grown by ``margin_m[link]`` (eps plus the cell's extent:
    what eq. 2 looks at) — lies wholly inside the camera's image and in front of it. Only for such a cell is the
    camera's "free" an observation; outside it, the camera says nothing (the paper's mapping assumes the
    workspace in view). The 8 corners of each capsule's box are projected, as ``raycast.capsule_bbox`` does."""
    n = geom.arm.n
    g = geom.grid
    out = np.ones((g,) * n, dtype=bool)
    for link in range(n):
        seg = geom.link_segments(link)  # (G^(link+1), 2, 3)
        r = float(geom.model_radius[link]) + float(margin_m[link])
        lo, hi = seg.min(axis=1) - r, seg.max(axis=1) + r
        inside = np.ones(seg.shape[0], dtype=bool)
        for k in range(8):
            corner = np.stack([hi[:, i] if (k >> i) & 1 else lo[:, i] for i in range(3)], axis=1)
            u, v, z = cam.project(corner)
            with np.errstate(divide="ignore", invalid="ignore"):
                inside &= (z > 1e-6) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        out &= inside.reshape((g,) * (link + 1) + (1,) * (n - link - 1))
    return out


def arm_segments(arm: ArmModel, q: FloatArray) -> FloatArray:
    """(n, 2, 3) world segments of the links at configuration q (z = 0 plane)."""
    p = arm.joint_positions(np.asarray(q, dtype=float))
    seg = np.zeros((arm.n, 2, 3))
    seg[:, 0, :2] = p[:-1]
    seg[:, 1, :2] = p[1:]
    return seg


def render_arm(cam: PinholeCamera, arm: ArmModel, q: FloatArray, pad: float = 0.0) -> tuple[FloatArray, FloatArray]:
    """Near/far depth maps of the physical arm at q, capsules grown by ``pad`` (inf/-inf off the arm)."""
    return render(cam, arm_segments(arm, q), arm.widths / 2.0 + pad)


def cell_extent_m(arm: ArmModel, axes: tuple[FloatArray, ...]) -> FloatArray:
    """Per link, how far any point of the link can move when q moves from a cell's centre to anywhere in
    the cell: the margin that makes a cell-centre test cover the whole cell (docs/perception.md).

    Turning joint j by |dq_j| <= h_j (half the cell size on axis j) moves every point distal to it along an
    arc of radius at most R_jl (joint j to the far end of link l, at most the sum of the link lengths from
    j to l), so by at most h_j R_jl; the joints act in sequence and each later rotation preserves the
    distances the earlier bound used, so the displacement is at most sum_j<=l h_j R_jl, for every q.
    """
    return pose_reach_m(arm, np.array([0.5 * float(a[1] - a[0]) if len(a) > 1 else 0.0 for a in axes]))


def pose_reach_m(arm: ArmModel, dq: FloatArray) -> FloatArray:
    """Per link, the farthest any of its points moves when each joint j turns by at most ``dq[j]``:
    sum_{j<=l} dq_j R_jl, R_jl = the sum of the link lengths from j to l (see :func:`cell_extent_m`)."""
    h = np.abs(np.asarray(dq, dtype=float))
    out = np.zeros(arm.n)
    for link in range(arm.n):
        out[link] = sum(h[j] * float(arm.lengths[j:link + 1].sum()) for j in range(link + 1))
    return out
