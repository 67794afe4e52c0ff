"""Antagonistic McKibben muscles on pulleys (Tondu-Lopez): forward torque/stiffness and the inverse map.

Per joint j with pulley radius R_j, the agonist contracts as q_j grows: eps_ag = eps0 + R q / l0,
eps_ant = eps0 - R q / l0; each muscle pulls F = pi r0^2 P [a (1 - k eps)^2 - b] >= 0 and the joint
torque is tau = R (F_ag - F_ant). Since F is linear in P, for a given total pressure P_t = P_ag + P_ant
the torque is affine in P_ag, which makes the inverse map closed-form.

Saturation choice (documented in docs/control.md): the total pressure P_t, i.e. the stiffness, is the
safety limit and always wins; torque yields. A requested P_t is first clipped to what the valves can
hold, then P_ag is clipped to the interval that keeps both muscles within [0, p_max].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from controller.config.robot import MuscleConfig, PressureConfig

FloatArray = NDArray[np.float64]
PA_PER_BAR = 1.0e5


@dataclass(frozen=True)
class ActuatorCommand:
    p_ag_bar: FloatArray
    p_ant_bar: FloatArray
    torque_nm: FloatArray  # torque the setpoints produce at the given q (after saturation)
    saturated: NDArray[np.bool_]


@dataclass(frozen=True)
class MuscleModel:
    r0: float
    l0: float
    a: float
    b: float
    k: float
    eps0: float
    radius: FloatArray
    p_max_bar: float
    pt_max_bar: float

    @classmethod
    def from_config(cls, m: MuscleConfig, p: PressureConfig) -> MuscleModel:
        alpha = math.radians(m.alpha0_deg)
        return cls(
            r0=m.r0_m, l0=m.l0_m, a=3.0 / math.tan(alpha) ** 2, b=1.0 / math.sin(alpha) ** 2, k=m.k,
            eps0=m.eps0, radius=np.array(m.pulley_radius_m, dtype=float),
            p_max_bar=p.p_max_bar, pt_max_bar=p.pt_max_bar,
        )

    @property
    def area(self) -> float:
        return math.pi * self.r0 ** 2

    def contractions(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        d = self.radius * np.asarray(q, dtype=float) / self.l0
        return self.eps0 + d, self.eps0 - d

    def force_per_bar(self, eps: FloatArray) -> FloatArray:
        """Muscle force per bar of gauge pressure at contraction ``eps`` (N/bar), never negative."""
        e = np.clip(eps, 0.0, 1.0 / self.k)
        return np.maximum(self.area * PA_PER_BAR * (self.a * (1.0 - self.k * e) ** 2 - self.b), 0.0)

    def dforce_per_bar(self, eps: FloatArray) -> FloatArray:
        """d(force_per_bar)/d(eps) where the force is positive (zero where it has saturated at 0)."""
        e = np.clip(eps, 0.0, 1.0 / self.k)
        live = self.a * (1.0 - self.k * e) ** 2 - self.b > 0
        return np.where(live, -2.0 * self.area * PA_PER_BAR * self.a * self.k * (1.0 - self.k * e), 0.0)

    def torque(self, q: FloatArray, p_ag_bar: FloatArray, p_ant_bar: FloatArray) -> FloatArray:
        e_ag, e_ant = self.contractions(q)
        return self.radius * (np.asarray(p_ag_bar) * self.force_per_bar(e_ag)
                              - np.asarray(p_ant_bar) * self.force_per_bar(e_ant))

    def stiffness(self, q: FloatArray, p_ag_bar: FloatArray, p_ant_bar: FloatArray) -> FloatArray:
        """Passive joint stiffness -d tau/dq (Nm/rad) at fixed muscle pressures."""
        e_ag, e_ant = self.contractions(q)
        dtau = self.radius ** 2 / self.l0 * (np.asarray(p_ag_bar) * self.dforce_per_bar(e_ag)
                                             + np.asarray(p_ant_bar) * self.dforce_per_bar(e_ant))
        return -dtau

    def stiffness_at_zero(self, pt_bar: FloatArray | float) -> FloatArray:
        """Stiffness at q = 0 for total pressure P_t: linear in P_t (docs/design.md#simulated-plant)."""
        e0 = np.full_like(self.radius, self.eps0)
        return -self.radius ** 2 / self.l0 * self.dforce_per_bar(e0) * np.asarray(pt_bar, dtype=float)

    def pt_limits(self) -> tuple[float, float]:
        return 0.0, min(self.pt_max_bar, 2.0 * self.p_max_bar)

    def command(self, q: FloatArray, tau_nm: FloatArray, pt_bar: FloatArray) -> ActuatorCommand:
        """Setpoints that give torque ``tau`` at total pressure ``pt``; P_t wins, torque yields."""
        q = np.asarray(q, dtype=float)
        lo, hi = self.pt_limits()
        pt = np.clip(np.asarray(pt_bar, dtype=float), lo, hi)
        e_ag, e_ant = self.contractions(q)
        c_ag, c_ant = self.force_per_bar(e_ag), self.force_per_bar(e_ant)
        denom = np.maximum(c_ag + c_ant, 1e-9)
        p_ag = (np.asarray(tau_nm, dtype=float) / self.radius + pt * c_ant) / denom
        p_lo = np.maximum(0.0, pt - self.p_max_bar)
        p_hi = np.minimum(self.p_max_bar, pt)
        p_ag_c = np.clip(p_ag, p_lo, p_hi)
        p_ant = pt - p_ag_c
        achieved = self.radius * (p_ag_c * c_ag - p_ant * c_ant)
        return ActuatorCommand(p_ag_c, p_ant, achieved, np.abs(p_ag_c - p_ag) > 1e-12)

    @cached_property
    def _scalars(self) -> tuple[list[float], float, float, float, float, float, float, float, float, float, float]:
        lo, hi = self.pt_limits()
        return ([float(r) for r in self.radius], self.area * PA_PER_BAR, self.a, self.b, self.k, self.eps0, self.l0,
                1.0 / self.k, self.p_max_bar, lo, hi)

    def command_into(self, q: FloatArray, tau_nm: FloatArray, pt_bar: FloatArray, p_ag_out: FloatArray,
                     p_ant_out: FloatArray, torque_out: FloatArray) -> int:
        """:meth:`command` for the loop: the same arithmetic in the same order on Python floats (no numpy
        temporaries, ~5x cheaper for 3 joints), written into preallocated arrays; returns the saturation bits
        (bit j: joint j's torque yielded). NaN propagates as in :meth:`command`."""
        radius, ab, a, b, k, eps0, l0, e_hi, p_max, lo, hi = self._scalars
        qs, taus, pts = q.tolist(), tau_nm.tolist(), pt_bar.tolist()
        bits = 0
        for j, r in enumerate(radius):
            pt = pts[j]
            pt = lo if pt < lo else (hi if pt > hi else pt)
            d = r * qs[j] / l0
            e = eps0 + d
            e = 0.0 if e < 0.0 else (e_hi if e > e_hi else e)
            u = 1.0 - k * e
            c_ag = ab * (a * (u * u) - b)
            c_ag = 0.0 if c_ag < 0.0 else c_ag
            e = eps0 - d
            e = 0.0 if e < 0.0 else (e_hi if e > e_hi else e)
            u = 1.0 - k * e
            c_ant = ab * (a * (u * u) - b)
            c_ant = 0.0 if c_ant < 0.0 else c_ant
            denom = c_ag + c_ant
            denom = 1e-9 if denom < 1e-9 else denom
            p_ag = (taus[j] / r + pt * c_ant) / denom
            p_lo = pt - p_max
            p_lo = 0.0 if p_lo < 0.0 else p_lo
            p_hi = pt if pt < p_max else p_max
            p_c = p_lo if p_ag < p_lo else (p_hi if p_ag > p_hi else p_ag)
            p_ant = pt - p_c
            p_ag_out[j] = p_c
            p_ant_out[j] = p_ant
            torque_out[j] = r * (p_c * c_ag - p_ant * c_ant)
            if abs(p_c - p_ag) > 1e-12:
                bits |= 1 << j
        return bits

    def stiffness_pct(self, pt_bar: FloatArray) -> FloatArray:
        return 100.0 * np.asarray(pt_bar, dtype=float) / self.pt_max_bar
