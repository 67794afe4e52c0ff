"""What the lock-step arm experiments (Table I, Fig. 11, hand, suite) share: adapters, runner set-up, JSON.

``StiffnessOnlyCForce`` + ``FRStiffness`` reproduce the paper's VST tests where "the obstacle avoidance
module is not executed": the C-Force is computed every cycle from the snapshot, only the stiffness policy
sees it, and the torque the loop adds is zero. Both are adapters around the service's plug-ins, so the
service itself is unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.cforce.base import CForce
from controller.config import Config
from controller.perception.cobstacle import CObstacleSnapshot
from controller.safety.stiffness import StiffnessPolicy, make_stiffness_policy
from sim.experiments.cspace_common import write_json

FloatArray = NDArray[np.float64]

__all__ = ["FRStiffness", "StiffnessOnlyCForce", "policy_for", "step_config", "write_json"]


class StiffnessOnlyCForce:
    """Computes the inner C-Force (kept in ``last``) but hands the loop zero torque."""

    def __init__(self, inner: CForce) -> None:
        self.inner = inner
        self.name = f"{inner.name}(stiffness only)"
        self.last = np.zeros(3)

    def __call__(self, snapshot: CObstacleSnapshot | None, q: FloatArray, qd: FloatArray, t: float) -> FloatArray:
        self.last = np.asarray(self.inner(snapshot, q, qd, t), dtype=float)
        return np.zeros(np.shape(q))

    def prepare(self, snapshot: CObstacleSnapshot) -> None:
        self.inner.prepare(snapshot)

    def reset(self) -> None:
        self.inner.reset()
        self.last = np.zeros(3)


@dataclass
class FRStiffness:
    """A stiffness policy fed the C-Force of a ``StiffnessOnlyCForce`` instead of the (zero) loop F_R."""

    inner: StiffnessPolicy
    source: StiffnessOnlyCForce

    @property
    def name(self) -> str:
        return self.inner.name

    def total_pressure(self, qd: FloatArray, f_r: FloatArray) -> FloatArray:
        return self.inner.total_pressure(qd, self.source.last)


def policy_for(cfg: Config, policy: str, lo_pct: float, hi_pct: float, period_s: float) -> StiffnessPolicy:
    """The configured stiffness policy with its range set to [lo_pct, hi_pct] % of P_t,max."""
    s = replace(cfg.stiffness, policy=policy, min_pct=lo_pct, max_pct=hi_pct)
    return make_stiffness_policy(s, cfg.pressure.pt_max_bar, period_s)


def step_config(cfg: Config, vmax_radps: float = 20.0, amax_radps2: float = 200.0) -> Config:
    """``cfg`` with the reference generator opened up so a move is (nearly) a step, as in the paper's tests."""
    c = replace(cfg.control, max_velocity_radps=(vmax_radps,) * 3, max_accel_radps2=(amax_radps2,) * 3)
    return replace(cfg, control=c)


def rounded(d: dict[str, Any], nd: int = 4) -> dict[str, Any]:
    return {k: (round(v, nd) if isinstance(v, float) else v) for k, v in d.items()}
