"""The distance function d(C_i, q) of F_RS: how fast a cell's repulsion K_S/d grows as q nears it.

- ``linear``:    d = ||q - C||            (1/r field, the paper's plain choice)
- ``quadratic``: d = ||q - C||^2          (1/r^2: weak far away, steep near the obstacle)
- ``shifted``:   d = ||q - C|| - shift    (1/(r - shift): the obstacle looks ``shift`` bigger, so the force
                                           grows without bound as q nears that inflated boundary)

Every d is floored at ``d_min`` so the force stays finite at (or inside) the boundary.

``taper``: each cell's K_S/d is also scaled by (1 - r/radius)^2, so a cell entering the C-Force radius
starts at zero force instead of a step — with hundreds of cells a step at the radius is what the clamp
turns into bang-bang F_R (and chatter) under camera noise. Off: the paper's plain sum.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

DistanceFn = Callable[[FloatArray], FloatArray]
KINDS = ("linear", "quadratic", "shifted")


@dataclass(frozen=True)
class DistanceSpec:
    kind: str
    shift: float = 0.0
    d_min: float = 1e-6
    taper: bool = False

    @property
    def code(self) -> int:
        """The kind as the compiled kernel's integer code."""
        return KINDS.index(self.kind)

    def __call__(self, r: FloatArray) -> FloatArray:
        r = np.asarray(r, dtype=float)
        if self.kind == "linear":
            return np.maximum(r, self.d_min)
        if self.kind == "quadratic":
            return np.maximum(r * r, self.d_min)
        return np.maximum(r - self.shift, self.d_min)


    def window(self, r: FloatArray, radius: float) -> FloatArray | float:
        """The taper's per-cell factor (1 without taper)."""
        if not self.taper:
            return 1.0
        return np.asarray((1.0 - np.asarray(r, dtype=float) / radius) ** 2, dtype=float)


def make_distance(kind: str, shift: float = 0.0, d_min: float = 1e-6, taper: bool = False) -> DistanceSpec:
    if kind not in KINDS:
        raise ValueError(f"unknown distance function {kind!r}: use linear, quadratic or shifted")
    return DistanceSpec(kind, shift, d_min, taper)
