"""Planar 3-link arm in a vertical plane: kinematics, Jacobians and the gravity vector.

Convention (shared by controller, plant, camera and C-space code): joint 1 sits at ``robot.base_xy_m``;
q = 0 points every link straight up (+y); positive angles turn counter-clockwise about +z (out of the
plane), so link i points along (-sin theta_i, cos theta_i) with theta_i = q_1 + ... + q_i. Links are
uniform rods with their mass at mid-length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.config.robot import RobotConfig

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ArmModel:
    lengths: FloatArray
    masses: FloatArray
    widths: FloatArray
    gravity: float
    base: FloatArray
    limits: FloatArray

    @classmethod
    def from_config(cls, robot: RobotConfig) -> ArmModel:
        return cls(
            lengths=np.array([link.length_m for link in robot.links]),
            masses=np.array([link.mass_kg for link in robot.links]),
            widths=np.array([link.width_m for link in robot.links]),
            gravity=robot.gravity_mps2,
            base=np.array(robot.base_xy_m, dtype=float),
            limits=np.array(robot.joint_limit_rad, dtype=float),
        )

    @property
    def n(self) -> int:
        return len(self.lengths)

    @property
    def reach(self) -> float:
        return float(self.lengths.sum())

    def joint_positions(self, q: FloatArray) -> FloatArray:
        """(n+1, 2) array: joint 1, joint 2, ..., the tool tip."""
        theta = np.cumsum(q)
        steps = self.lengths[:, None] * np.stack([-np.sin(theta), np.cos(theta)], axis=1)
        return np.vstack([self.base, self.base + np.cumsum(steps, axis=0)])

    def link_centres(self, q: FloatArray) -> FloatArray:
        p = self.joint_positions(q)
        return 0.5 * (p[:-1] + p[1:])

    def point_jacobian(self, q: FloatArray, link: int, s: float) -> FloatArray:
        """2 x n Jacobian of the point at fraction ``s`` in [0, 1] along link ``link`` (0-based)."""
        theta = np.cumsum(q)
        dirs = np.stack([-np.sin(theta), np.cos(theta)], axis=1)
        pt = self.joint_positions(q)[link] + s * self.lengths[link] * dirs[link]
        origins = self.joint_positions(q)[: self.n]
        jac = np.zeros((2, self.n))
        for j in range(link + 1):
            r = pt - origins[j]
            jac[:, j] = (-r[1], r[0])  # z x r
        return jac

    def tip_jacobian(self, q: FloatArray) -> FloatArray:
        return self.point_jacobian(q, self.n - 1, 1.0)

    def gravity_torque(self, q: FloatArray) -> FloatArray:
        """G(q) = dU/dq; the torque that holds the arm still against gravity is +G(q)."""
        theta = np.cumsum(q)
        s = np.sin(theta)
        g = np.zeros(self.n)
        for i in range(self.n):
            # d y_ci / d q_j = -(sum_{j<=k<i} L_k sin th_k) - L_i/2 sin th_i for j <= i
            for j in range(i + 1):
                dy = -float(np.dot(self.lengths[j:i], s[j:i])) - 0.5 * self.lengths[i] * s[i]
                g[j] += self.masses[i] * self.gravity * dy
        return g

    def within_limits(self, q: FloatArray, margin: float = 0.0) -> bool:
        return bool(np.all(np.abs(q) <= self.limits + margin))
