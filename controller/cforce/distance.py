"""The distance function d(C_i, q) of F_RS: how fast a cell's repulsion K_S/d grows as q nears it.

- ``linear``:    d = ||q - C||            (1/r field, the paper's plain choice)
- ``quadratic``: d = ||q - C||^2          (1/r^2: weak far away, steep near the obstacle)
- ``shifted``:   d = ||q - C|| - shift    (1/(r - shift): the obstacle looks ``shift`` bigger, so the force
                                           grows without bound as q nears that inflated boundary)

Every d is floored at ``d_min`` so the force stays finite at (or inside) the boundary.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
DistanceFn = Callable[[FloatArray], FloatArray]


def make_distance(kind: str, shift: float = 0.0, d_min: float = 1e-6) -> DistanceFn:
    if kind == "linear":
        return lambda r: np.maximum(r, d_min)
    if kind == "quadratic":
        return lambda r: np.maximum(r * r, d_min)
    if kind == "shifted":
        return lambda r: np.maximum(r - shift, d_min)
    raise ValueError(f"unknown distance function {kind!r}: use linear, quadratic or shifted")
