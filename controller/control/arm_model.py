"""Planar 3-link arm in a vertical plane: kinematics, Jacobians and the gravity vector.

Convention (shared by controller, plant, camera and C-space code): joint 1 sits at ``robot.base_xy_m``;
q = 0 points every link straight up (+y); positive angles turn counter-clockwise about +z (out of the
plane), so link i points along (-sin theta_i, cos theta_i) with theta_i = q_1 + ... + q_i. Links are
uniform rods with their mass at mid-length; each link's inertia about its centre is that of a rounded box
of length L + w and width w, m ((L + w)^2 + w^2) / 12 — what the simulated plant's rigid bodies use
(pymunk's segment moment), so M(q) here and the plant's dynamics agree for the nominal parameters.

Dynamics (for the contact observer, controller/safety/contact.py): M(q) qdd + C(q, qd) qd + G(q) = tau + tau_ext.
In absolute angles theta = S q (S lower-triangular ones) the inertia is M_theta = B o cos(theta_i - theta_l)
+ diag(I), B_il = sum_{k >= max(i, l)} m_k l_i^(k) l_l^(k) with l_i^(k) = L_i (i < k) or L_i / 2 (i = k);
M(q) = S^T M_theta S. The observer needs p = M qd and C^T qd = d/dq (1/2 qd^T M qd) at fixed qd.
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

    def joint_positions_many(self, qs: FloatArray) -> FloatArray:
        """(k, n+1, 2): :meth:`joint_positions` at each of the configurations ``qs`` (k, n), in one pass."""
        theta = np.cumsum(qs, axis=1)
        steps = self.lengths[None, :, None] * np.stack([-np.sin(theta), np.cos(theta)], axis=2)
        base = np.broadcast_to(np.asarray(self.base, dtype=float), (qs.shape[0], 1, 2))
        return np.concatenate([base, base + np.cumsum(steps, axis=1)], axis=1)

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

    @property
    def link_inertia(self) -> FloatArray:
        """Each link's moment of inertia about its centre (kg m^2), as the plant's bodies have it."""
        return self.masses * ((self.lengths + self.widths) ** 2 + self.widths ** 2) / 12.0

    def _b_matrix(self) -> FloatArray:
        n = self.n
        b = np.zeros((n, n))
        for k in range(n):
            lk = np.where(np.arange(n) < k, self.lengths, 0.5 * self.lengths)
            lk[k + 1:] = 0.0
            b += self.masses[k] * np.outer(lk, lk)
        return b

    def mass_matrix(self, q: FloatArray) -> FloatArray:
        """M(q) (n x n, kg m^2) in relative joint coordinates."""
        theta = np.cumsum(np.asarray(q, dtype=float))
        mt = self._b_matrix() * np.cos(theta[:, None] - theta[None, :]) + np.diag(self.link_inertia)
        s = np.tril(np.ones((self.n, self.n)))
        return np.asarray(s.T @ mt @ s)

    def coriolis_transpose_qd(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        """C(q, qd)^T qd = d/dq (1/2 qd^T M(q) qd) at fixed qd (Nm): the term the momentum observer integrates."""
        theta = np.cumsum(np.asarray(q, dtype=float))
        w = np.cumsum(np.asarray(qd, dtype=float))
        sn = np.sin(theta[:, None] - theta[None, :])
        d_theta = -np.sum(self._b_matrix() * sn * np.outer(w, w), axis=1)
        return np.asarray(np.cumsum(d_theta[::-1])[::-1])  # S^T d_theta

    def coriolis_matrix(self, q: FloatArray, qd: FloatArray, h: float = 1e-6) -> FloatArray:
        """C(q, qd) from the Christoffel symbols of M (numerical dM/dq); M_dot - 2C is skew (tests)."""
        n = self.n
        q = np.asarray(q, dtype=float)
        dm = np.zeros((n, n, n))  # dm[k] = dM/dq_k
        for k in range(n):
            e = np.zeros(n)
            e[k] = h
            dm[k] = (self.mass_matrix(q + e) - self.mass_matrix(q - e)) / (2 * h)
        c = np.zeros((n, n))
        for i in range(n):
            for j in range(n):
                c[i, j] = sum(0.5 * (dm[k][i, j] + dm[j][i, k] - dm[i][k, j]) * qd[k] for k in range(n))
        return c

    def effective_mass(self, q: FloatArray, link: int, s: float = 1.0, direction: FloatArray | None = None) -> float:
        """The arm's effective mass (kg) at fraction ``s`` of link ``link`` along ``direction`` (default: the
        link's normal, how a body across the arm meets it): 1 / (u^T J M^-1 J^T u) (ISO/TS 15066 Annex A)."""
        q = np.asarray(q, dtype=float)
        jac = self.point_jacobian(q, link, s)
        if direction is None:
            th = float(np.sum(q[: link + 1]))
            direction = np.array([-np.cos(th), -np.sin(th)])  # perpendicular to the link (-sin th, cos th)
        u = np.asarray(direction, dtype=float)
        u = u / max(float(np.linalg.norm(u)), 1e-12)
        inv = float(u @ jac @ np.linalg.solve(self.mass_matrix(q), jac.T @ u))
        return 1.0 / max(inv, 1e-9)

    def within_limits(self, q: FloatArray, margin: float = 0.0) -> bool:
        return bool(np.all(np.abs(q) <= self.limits + margin))
