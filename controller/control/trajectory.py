"""A smooth point-to-point reference: straight line in joint space with a trapezoidal speed profile.

All joints move along ``q0 + s(t) (q1 - q0)`` with one normalised profile ``s`` in [0, 1], so they start
and arrive together; ``s`` is limited so that no joint exceeds its ``max_velocity`` or ``max_accel``
(control.*). Retargeting starts a new segment from the current reference (position continuous; the
Arimoto law damps the measured velocity, not the reference's, so a velocity step there is harmless).

Time scaling (:meth:`set_rate`): the profile advances at ``rate`` times the clock, so the safety layer's speed
and separation monitoring slows the reference along its path (0 = a protective stop on the path, 1 = the
planned profile) without re-planning; with the rate never changed the reference is exactly the planned one.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class PointToPoint:
    def __init__(self, max_velocity: FloatArray | tuple[float, ...], max_accel: FloatArray | tuple[float, ...],
                 q_start: FloatArray | tuple[float, ...] | None = None) -> None:
        self.vmax = np.asarray(max_velocity, dtype=float)
        self.amax = np.asarray(max_accel, dtype=float)
        n = len(self.vmax)
        self.q0 = np.zeros(n) if q_start is None else np.array(q_start, dtype=float)
        self.q1 = self.q0.copy()
        self.t0 = 0.0
        self.duration = 0.0
        self._sv = 1.0
        self._sa = 1.0
        self._tacc = 0.0
        self.q_ref = self.q0.copy()
        self.qd_ref = np.zeros(n)
        self._delta = np.zeros(n)
        self.rate = 1.0
        self._tau0 = 0.0  # profile time reached when the rate last changed
        self._t_set = 0.0  # clock time of that change (the segment's start if it never changed)

    @property
    def target(self) -> FloatArray:
        return self.q1

    def hold(self, q: FloatArray | tuple[float, ...], t: float) -> None:
        """Stand still at ``q`` (start-up, after a reset)."""
        self.q0[:] = q
        self.q1[:] = q
        self.q_ref[:] = q
        self.qd_ref[:] = 0.0
        self._delta[:] = 0.0
        self.t0, self.duration = t, 0.0
        self._tau0, self._t_set = 0.0, t

    def set_rate(self, rate: float, t: float) -> None:
        """Run the profile at ``rate`` (>= 0) times the clock from ``t`` on (position continuous)."""
        rate = max(0.0, float(rate))
        if rate == self.rate:
            return
        self._tau0 = self._profile_time(t)
        self._t_set = t
        self.rate = rate

    def _profile_time(self, t: float) -> float:
        if self.rate == 1.0 and self._tau0 == 0.0:
            return t - self.t0  # the unscaled case, exactly as planned
        return self._tau0 + (t - self._t_set) * self.rate

    def move_to(self, target: FloatArray | tuple[float, ...], t: float) -> float:
        """Start a segment from the current reference to ``target`` at time ``t``; returns its duration."""
        self.q0[:] = self.q_ref
        self.q1[:] = target
        np.subtract(self.q1, self.q0, out=self._delta)
        dist = np.abs(self._delta)
        moving = dist > 1e-12
        self.t0 = t
        self._tau0, self._t_set = 0.0, t
        if not np.any(moving):
            self.duration = 0.0
            return 0.0
        sv = float(np.min(self.vmax[moving] / dist[moving]))
        sa = float(np.min(self.amax[moving] / dist[moving]))
        if sv * sv / sa >= 1.0:  # triangular: never reaches cruise speed
            sv = math.sqrt(sa)
        self._sv, self._sa = sv, sa
        self._tacc = sv / sa
        self.duration = self._tacc + 1.0 / sv
        return self.duration

    def _s(self, tau: float) -> tuple[float, float]:
        """The normalised profile and its rate at profile time ``tau``."""
        if tau >= self.duration or self.duration <= 0.0:
            return 1.0, 0.0
        if tau <= 0.0:
            return 0.0, 0.0
        sa, sv, ta = self._sa, self._sv, self._tacc
        if tau < ta:
            return 0.5 * sa * tau * tau, sa * tau
        if tau < self.duration - ta:
            return 0.5 * sa * ta * ta + sv * (tau - ta), sv
        r = self.duration - tau
        return 1.0 - 0.5 * sa * r * r, sa * r

    def update(self, t: float) -> FloatArray:
        """Reference at time ``t`` (also stored in ``q_ref``/``qd_ref``)."""
        s, sd = self._s(self._profile_time(t))
        np.multiply(self._delta, s, out=self.q_ref)
        self.q_ref += self.q0
        np.multiply(self._delta, sd * self.rate, out=self.qd_ref)
        return self.q_ref

    def at(self, t: float | FloatArray) -> FloatArray:
        """Where the reference will be at time(s) ``t`` on the current segment at the current rate, without
        moving it: (n,) for a scalar, (k, n) for k times (the safety layer's look-ahead)."""
        ts = np.atleast_1d(np.asarray(t, dtype=float))
        tau = self._tau0 + (ts - self._t_set) * self.rate  # _profile_time, elementwise
        if self.duration <= 0.0:
            s = np.ones_like(tau)
        else:
            sa, sv, ta, d = self._sa, self._sv, self._tacc, self.duration
            tc = np.clip(tau, 0.0, d)
            r = d - tc
            s = np.where(tc < ta, 0.5 * sa * tc * tc,
                         np.where(tc < d - ta, 0.5 * sa * ta * ta + sv * (tc - ta), 1.0 - 0.5 * sa * r * r))
        out = self.q0 + s[:, None] * self._delta
        return out[0] if np.ndim(t) == 0 else out

    def done(self, t: float) -> bool:
        return self._profile_time(t) >= self.duration - 1e-9
