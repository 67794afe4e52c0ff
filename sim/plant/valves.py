"""Proportional pressure valves: dead time, then a first-order lag, saturating at the supply limits.

Each of the 3 x 2 muscle channels follows its setpoint as dp/dt = (p_set(t - T_d) - p) / tau. A setpoint is
clipped to [0, p_max] when it is given, then becomes effective exactly T_d later; the lag is integrated in
closed form between setpoint changes, also inside a physics substep, so the response does not depend on the
substep size or on where a command falls between substeps.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class ValveBank:
    def __init__(self, n_joints: int, lag_s: float, dead_time_s: float, p_max_bar: float,
                 p0_bar: FloatArray) -> None:
        self._lag = lag_s
        self._dead = dead_time_s
        self._p_max = p_max_bar
        self.pressure: FloatArray = np.clip(np.array(p0_bar, dtype=float).reshape(n_joints, 2), 0.0, p_max_bar)
        self._target: FloatArray = self.pressure.copy()  # effective (delayed) setpoint
        self.setpoint: FloatArray = self.pressure.copy()  # newest commanded setpoint (clipped)
        self._pending: deque[tuple[float, int, float, float]] = deque()

    def command(self, t: float, joint: int, p_ag_bar: float, p_ant_bar: float) -> None:
        """Setpoints given at time ``t``; they reach the lag stage at ``t + dead_time``."""
        ag = min(max(float(p_ag_bar), 0.0), self._p_max)
        ant = min(max(float(p_ant_bar), 0.0), self._p_max)
        if not (math.isfinite(ag) and math.isfinite(ant)):
            return  # a NaN setpoint is ignored: a real valve driver would reject the frame
        self.setpoint[joint] = (ag, ant)
        self._pending.append((t + self._dead, joint, ag, ant))

    def fill(self, p: FloatArray) -> None:
        """Set pressures, setpoints and targets at once (initial conditions and tests), dropping pending ones."""
        self.pressure[:] = np.clip(np.asarray(p, dtype=float).reshape(self.pressure.shape), 0.0, self._p_max)
        self._target[:] = self.pressure
        self.setpoint[:] = self.pressure
        self._pending.clear()

    def _relax(self, span: float) -> None:
        if span <= 0.0:
            return
        if self._lag <= 0.0:
            self.pressure[:] = self._target
            return
        f = math.exp(-span / self._lag)
        self.pressure[:] = self._target + (self.pressure - self._target) * f

    def pressure_ahead(self, joint: int, span: float) -> tuple[float, float]:
        """The pressures of ``joint`` ``span`` seconds after the last ``advance``, toward the current target
        (read-only: a sample taken between two physics substeps)."""
        p, tgt = self.pressure[joint], self._target[joint]
        if span <= 0.0:
            return float(p[0]), float(p[1])
        if self._lag <= 0.0:
            return float(tgt[0]), float(tgt[1])
        f = math.exp(-span / self._lag)
        return float(tgt[0] + (p[0] - tgt[0]) * f), float(tgt[1] + (p[1] - tgt[1]) * f)

    def advance(self, t0: float, t1: float) -> None:
        """Integrate the channels from ``t0`` to ``t1``, switching targets at their exact effective times."""
        t = t0
        pending = self._pending
        while pending and pending[0][0] <= t1:
            t_eff, joint, ag, ant = pending.popleft()
            if t_eff > t:
                self._relax(t_eff - t)
                t = t_eff
            self._target[joint, 0] = ag
            self._target[joint, 1] = ant
            if self._lag <= 0.0:
                self.pressure[joint] = (ag, ant)
        self._relax(t1 - t)
