"""An ellipse C-obstacle moving at constant velocity: exact membership, signed clearance, rasterisation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.perception.cobstacle import CObstacleSnapshot

FloatArray = NDArray[np.float64]

_BOUNDARY_POINTS = 720


@dataclass(frozen=True)
class Ellipse:
    centre: tuple[float, float]
    semi_axes: tuple[float, float]
    angle_rad: float = 0.0
    velocity: tuple[float, float] = (0.0, 0.0)

    def centre_at(self, t: float) -> FloatArray:
        return np.asarray(self.centre, dtype=float) + t * np.asarray(self.velocity, dtype=float)

    def _local(self, q: FloatArray, t: float) -> FloatArray:
        """Points in the ellipse frame (axes along the semi-axes); q has shape (..., 2)."""
        c, s = np.cos(self.angle_rad), np.sin(self.angle_rad)
        d = np.asarray(q, dtype=float) - self.centre_at(t)
        return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)

    def contains(self, q: FloatArray, t: float) -> NDArray[np.bool_]:
        p = self._local(q, t)
        a, b = self.semi_axes
        return np.asarray((p[..., 0] / a) ** 2 + (p[..., 1] / b) ** 2 <= 1.0)

    def boundary(self, t: float, n: int = 200) -> FloatArray:
        """(n, 2) points on the boundary in C-space coordinates (for plots)."""
        th = np.linspace(0.0, 2.0 * np.pi, n)
        a, b = self.semi_axes
        c, s = np.cos(self.angle_rad), np.sin(self.angle_rad)
        x, y = a * np.cos(th), b * np.sin(th)
        return np.stack([c * x - s * y, s * x + c * y], axis=1) + self.centre_at(t)

    def clearance(self, q: FloatArray, t: float) -> float:
        """Signed distance from q to the boundary (negative inside), to a fine boundary polygon."""
        p = self._local(q, t)
        th = np.linspace(0.0, 2.0 * np.pi, _BOUNDARY_POINTS, endpoint=False)
        a, b = self.semi_axes
        d = float(np.min(np.hypot(a * np.cos(th) - p[0], b * np.sin(th) - p[1])))
        return -d if bool(self.contains(q, t)) else d

    def rasterise(self, axes: tuple[FloatArray, FloatArray], t: float, seq: int) -> CObstacleSnapshot:
        """The snapshot the C-Force sees: cells whose centre lies in the ellipse at time t, stamped t."""
        gx, gy = np.meshgrid(axes[0], axes[1], indexing="ij")
        occ = self.contains(np.stack([gx, gy], axis=-1), t)
        return CObstacleSnapshot(np.ascontiguousarray(occ), axes, stamp=t, seq=seq)
