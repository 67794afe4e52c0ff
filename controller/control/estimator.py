"""Joint position and velocity from quantised encoder samples.

The encoder board answers each SYNC with one sample; the velocity is the backward difference of new
samples (a repeated sample — same stamp — is not a new measurement and leaves the estimate untouched),
low-passed at ``control.velocity_filter_hz`` with a first-order filter discretised exactly for the actual
sample interval, so a dropped frame does not change the filter's bandwidth.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class JointEstimator:
    def __init__(self, n: int, cutoff_hz: float, max_gap_s: float = 0.1) -> None:
        self.n = n
        self.w = 2.0 * math.pi * cutoff_hz
        self.max_gap_s = max_gap_s
        self.q = np.zeros(n)
        self.qd = np.zeros(n)
        self._stamp: float | None = None
        self._raw = np.zeros(n)

    @property
    def initialised(self) -> bool:
        return self._stamp is not None

    @property
    def stamp(self) -> float:
        """Sampling time of the newest sample in ``q``/``qd`` (NaN before the first)."""
        return math.nan if self._stamp is None else self._stamp

    def reset(self) -> None:
        self._stamp = None
        self.qd[:] = 0.0

    def update(self, q_meas: FloatArray | tuple[float, ...], stamp: float) -> bool:
        """Feed a sample taken at ``stamp``; False if it was not new. Estimates stay in ``q``/``qd``."""
        if self._stamp is not None and stamp <= self._stamp:
            return False
        if self._stamp is None or stamp - self._stamp > self.max_gap_s:
            # first sample or after a long gap: no meaningful difference, restart at rest
            self.q[:] = q_meas
            self.qd[:] = 0.0
            self._stamp = stamp
            return True
        dt = stamp - self._stamp
        alpha = 1.0 - math.exp(-self.w * dt)
        # Python floats (the vector form allocates a temporary per operation): same arithmetic, same order
        qm = q_meas.tolist() if isinstance(q_meas, np.ndarray) else [float(x) for x in q_meas]
        q, qd = self.q.tolist(), self.qd.tolist()
        out_qd, out_q = self.qd, self.q  # element stores: a list into a slice costs 5x more
        for j, (m, p, v) in enumerate(zip(qm, q, qd, strict=True)):
            out_qd[j] = v + alpha * ((m - p) / dt - v)
            out_q[j] = m
        self._stamp = stamp
        return True
