"""Stiffness policies: the total pressure P_t per joint the loop asks of the muscles (paper §IV).

A policy maps the joint velocity and the repulsive C-Force to P_t (bar) per joint. The constant policy
lives here; the paper's variable ones (V-VST, CF-VST, combined) are added beside it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class StiffnessPolicy(Protocol):
    name: str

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
