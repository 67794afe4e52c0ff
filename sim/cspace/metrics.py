"""Per-method figures of merit of one simulated run."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .run import Run


@dataclass(frozen=True)
class Metrics:
    collided: bool
    time_to_target_s: float | None
    """None when the target was not reached (collision or timeout)."""
    min_clearance: float
    """Smallest signed distance to the true ellipse (rad; negative = penetrated)."""
    path_length: float
    smoothness: float
    """Integral of the squared jerk of the point, int |da/dt|^2 dt (rad^2/s^5); lower is smoother."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def squared_jerk_integral(acc: np.ndarray, dt: float) -> float:
    if acc.shape[0] < 2:
        return 0.0
    jerk = np.diff(acc, axis=0) / dt
    return float(np.sum(jerk * jerk) * dt)


def metrics_of(run: Run) -> Metrics:
    steps = np.diff(run.q, axis=0)
    return Metrics(
        collided=run.collided,
        time_to_target_s=run.time_to_target_s,
        min_clearance=float(np.min(run.clearance)) if run.clearance.size else float("inf"),
        path_length=float(np.sum(np.linalg.norm(steps, axis=1))),
        smoothness=squared_jerk_integral(run.acc, run.dt),
    )
