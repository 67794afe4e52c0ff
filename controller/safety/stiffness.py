"""Stiffness policies: the total pressure P_t per joint the loop asks of the muscles (paper §IV).

A policy maps joint velocity and repulsive C-Force to P_t (bar) per joint, always inside the configured range
[min_pct, max_pct] of pt_max ("100-68 %" for V-VST/CF-VSTa, "100-30 %" for CF-VSTb):

- ``max`` / ``min`` / ``constant``: P_t fixed at max_pct / min_pct / constant_pct.
- ``v_vst``:    P_t = K1 / |qd_j|                  ("fast and soft"; sigma v = K1, eq. 1 linearised)
- ``cf_vst``:   P_t = K2 / |F_R,j|                 (soft only when the C-Force says a collision is near)
- ``combined``: P_t = (K1 - gamma |F_R,j|) / |qd_j|  (redundant: soft when fast, softer near obstacles)

Singularities: qd_j -> 0 or F_R,j -> 0 make the quotient unbounded, so it is clamped to the maximum (a joint
at rest or far from every obstacle is stiff: CF-VST equals MAX in free motion). A numerator <= 0 in the
combined policy (gamma |F_R| >= K1: obstacle close) gives the minimum, also at qd_j = 0, because the
collision risk term wins. A NaN input (a broken estimate) gives the minimum: soft is the safe side for an
impact. V-VST is stiff when clamped against a person (qd -> 0): the paper's known weakness.
Optional smoothing (``RiseLimited``) delays stiffening only; softening is never delayed, since that is the
safety-relevant direction.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from controller.config.cforce import StiffnessConfig

FloatArray = NDArray[np.float64]


class StiffnessPolicy(Protocol):
    @property
    def name(self) -> str:
        """Policy name for telemetry (read-only, so frozen dataclasses satisfy the protocol)."""
        ...

    def total_pressure(self, qd: FloatArray, f_r: FloatArray) -> FloatArray:
        """P_t per joint (bar) from joint velocity (rad/s) and repulsive C-Force (Nm)."""
        ...


@dataclass(frozen=True)
class ConstantStiffness:
    pt_max_bar: float
    pct: float = 100.0
    name: str = "constant"

    def total_pressure(self, qd: FloatArray, f_r: FloatArray) -> FloatArray:
        return np.full(np.shape(qd), self.pt_max_bar * self.pct / 100.0)


def _quotient(num: FloatArray, den: FloatArray, lo: float, hi: float) -> FloatArray:
    """num/|den| clamped to [lo, hi]; den = 0 gives hi for num > 0 and lo for num <= 0; NaN gives lo."""
    num = np.asarray(num, dtype=float)
    den = np.abs(np.asarray(den, dtype=float))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        p = np.where(den > 0.0, num / np.where(den > 0.0, den, 1.0), np.where(num > 0.0, np.inf, -np.inf))
    p = np.where((num <= 0.0) | np.isnan(num) | np.isnan(den), lo, p)
    return np.clip(p, lo, hi)


@dataclass(frozen=True)
class VelocityVST:
    """V-VST: P_t = K1/|qd_j|, in [lo, hi] bar."""

    k1: float
    lo_bar: float
    hi_bar: float
    name: str = "v_vst"

    def total_pressure(self, qd: FloatArray, f_r: FloatArray) -> FloatArray:
        return _quotient(np.full(np.shape(qd), self.k1), qd, self.lo_bar, self.hi_bar)


@dataclass(frozen=True)
class CForceVST:
    """CF-VST: P_t = K2/|F_R,j|, in [lo, hi] bar; MAX in free motion (F_R = 0)."""

    k2: float
    lo_bar: float
    hi_bar: float
    name: str = "cf_vst"

    def total_pressure(self, qd: FloatArray, f_r: FloatArray) -> FloatArray:
        return _quotient(np.full(np.shape(f_r), self.k2), f_r, self.lo_bar, self.hi_bar)


@dataclass(frozen=True)
class CombinedVST:
    """P_t = (K1 - gamma |F_R,j|)/|qd_j|, in [lo, hi] bar."""

    k1: float
    gamma: float
    lo_bar: float
    hi_bar: float
    name: str = "combined"

    def total_pressure(self, qd: FloatArray, f_r: FloatArray) -> FloatArray:
        num = self.k1 - self.gamma * np.abs(np.asarray(f_r, dtype=float))
        return _quotient(num, qd, self.lo_bar, self.hi_bar)


@dataclass
class RiseLimited:
    """Wraps a policy: P_t may rise at most ``rate_bar_per_s`` per call period, and falls at once."""

    inner: StiffnessPolicy
    rate_bar_per_s: float
    period_s: float
    name: str = ""
    _last: FloatArray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.name = self.name or self.inner.name

    def total_pressure(self, qd: FloatArray, f_r: FloatArray) -> FloatArray:
        p = self.inner.total_pressure(qd, f_r)
        if self._last is not None and self._last.shape == p.shape:
            p = np.minimum(p, self._last + self.rate_bar_per_s * self.period_s)
        self._last = p
        return p

    def reset(self) -> None:
        self._last = None


def stiffness_pct(pt_bar: FloatArray, pt_max_bar: float) -> FloatArray:
    """Stiffness in % of MAX (stiffness is proportional to P_t, docs/design.md#simulated-plant)."""
    return np.asarray(pt_bar, dtype=float) * (100.0 / pt_max_bar)


def make_stiffness_policy(cfg: StiffnessConfig, pt_max_bar: float, period_s: float | None = None) -> StiffnessPolicy:
    """The configured policy; with ``period_s`` and ``cfg.rise_limit_pct_per_s > 0`` stiffening is rate limited."""
    lo, hi = pt_max_bar * cfg.min_pct / 100.0, pt_max_bar * cfg.max_pct / 100.0
    policy: StiffnessPolicy
    if cfg.policy == "max":
        policy = ConstantStiffness(pt_max_bar, cfg.max_pct, name="max")
    elif cfg.policy == "min":
        policy = ConstantStiffness(pt_max_bar, cfg.min_pct, name="min")
    elif cfg.policy == "constant":
        policy = ConstantStiffness(pt_max_bar, cfg.constant_pct)
    elif cfg.policy == "v_vst":
        policy = VelocityVST(cfg.k1, lo, hi)
    elif cfg.policy == "cf_vst":
        policy = CForceVST(cfg.k2, lo, hi)
    elif cfg.policy == "combined":
        policy = CombinedVST(cfg.k1, cfg.gamma, lo, hi)
    else:
        raise ValueError(f"unknown stiffness policy {cfg.policy!r}")
    if period_s is not None and period_s > 0.0 and cfg.rise_limit_pct_per_s > 0.0:
        policy = RiseLimited(policy, pt_max_bar * cfg.rise_limit_pct_per_s / 100.0, period_s)
    return policy
