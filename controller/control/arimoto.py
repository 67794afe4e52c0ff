"""The paper's free-motion controller (Arimoto): PD on the joint error plus gravity compensation.

tau_C = Kp (q_ref - q) - Kd qdot + G(q). With G from :class:`ArmModel` this is globally asymptotically
stable for a constant reference on a rigid arm; the valve lag of the pneumatic plant is what limits the
gains (tuned in lock-step on the simulated plant, see docs/control.md).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from controller.control.arm_model import ArmModel

FloatArray = NDArray[np.float64]


class ArimotoController:
    def __init__(self, arm: ArmModel, kp: FloatArray | tuple[float, ...], kd: FloatArray | tuple[float, ...],
                 gravity_compensation: bool = True) -> None:
        self.arm = arm
        self.kp = np.asarray(kp, dtype=float)
        self.kd = np.asarray(kd, dtype=float)
        self.gravity_compensation = gravity_compensation
        self.tau = np.zeros(arm.n)
        self.gravity = np.zeros(arm.n)
        # G_j = -g sum_{k>=j} c_k sin(theta_k), c_k = L_k (sum_{i>k} m_i) + m_k L_k / 2: the same dU/dq as
        # ArmModel.gravity_torque in three vector operations (tests hold the two equal)
        m, L = arm.masses, arm.lengths
        outboard = np.concatenate([np.cumsum(m[::-1])[::-1][1:], [0.0]])
        self._gc = -arm.gravity * (L * outboard + 0.5 * m * L)
        self._theta = np.zeros(arm.n)
        # the loop's path (:meth:`torque`) works on Python floats: the same arithmetic as the vector form
        # above without a dozen numpy temporaries per cycle (tests hold the two bitwise equal)
        self._gc_l = [float(x) for x in self._gc]
        self._kp_l = [float(x) for x in np.broadcast_to(self.kp, (arm.n,))]
        self._kd_l = [float(x) for x in np.broadcast_to(self.kd, (arm.n,))]
        self._g_l = [0.0] * arm.n

    def gravity_torque(self, q: FloatArray) -> FloatArray:
        np.cumsum(q, out=self._theta)
        np.sin(self._theta, out=self._theta)
        self._theta *= self._gc
        self.gravity[:] = np.cumsum(self._theta[::-1])[::-1]
        return self.gravity

    def torque_vector(self, q: FloatArray, qd: FloatArray, q_ref: FloatArray) -> FloatArray:
        """The numpy reference of :meth:`torque` (same result, bit for bit)."""
        if self.gravity_compensation:
            self.gravity_torque(q)
        np.subtract(q_ref, q, out=self.tau)
        self.tau *= self.kp
        self.tau -= self.kd * qd
        self.tau += self.gravity
        return self.tau

    def torque(self, q: FloatArray, qd: FloatArray, q_ref: FloatArray) -> FloatArray:
        """tau_C (Nm) into ``self.tau`` (returned; copy it if you keep it past the next call)."""
        qs, qds, refs = q.tolist(), qd.tolist(), q_ref.tolist()
        g = self._g_l
        if self.gravity_compensation:
            th = 0.0
            for j, gc in enumerate(self._gc_l):
                th += qs[j]
                g[j] = math.sin(th) * gc
            acc = 0.0
            for j in range(len(g) - 1, -1, -1):
                acc += g[j]
                g[j] = acc
        kp, kd, tau, grav = self._kp_l, self._kd_l, self.tau, self.gravity
        for j, gj in enumerate(g):  # element stores: a list into a slice costs 5x more
            grav[j] = gj
            tau[j] = (refs[j] - qs[j]) * kp[j] - kd[j] * qds[j] + gj
        return self.tau
