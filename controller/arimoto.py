"""The paper's free-motion controller (Arimoto): PD on the joint error plus gravity compensation.

tau_C = Kp (q_ref - q) - Kd qdot + G(q). With G from :class:`ArmModel` this is globally asymptotically
stable for a constant reference on a rigid arm; the valve lag of the pneumatic plant is what limits the
gains (tuned in lock-step on the simulated plant, see docs/control.md).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .arm_model import ArmModel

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

    def gravity_torque(self, q: FloatArray) -> FloatArray:
        np.cumsum(q, out=self._theta)
        np.sin(self._theta, out=self._theta)
        self._theta *= self._gc
        self.gravity[:] = np.cumsum(self._theta[::-1])[::-1]
        return self.gravity

    def torque(self, q: FloatArray, qd: FloatArray, q_ref: FloatArray) -> FloatArray:
        """tau_C (Nm) into ``self.tau`` (returned; copy it if you keep it past the next call)."""
        if self.gravity_compensation:
            self.gravity_torque(q)
        np.subtract(q_ref, q, out=self.tau)
        self.tau *= self.kp
        self.tau -= self.kd * qd
        self.tau += self.gravity
        return self.tau
