"""Per-method figures of merit of one simulated run."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray


class RunTrace(Protocol):
    """What the figures of merit read of a run (``sim.cspace.run.Run`` has it; no import back to it)."""

    dt: float
    q: NDArray[np.float64]
    acc: NDArray[np.float64]
    clearance: NDArray[np.float64]
    collided: bool
    time_to_target_s: float | None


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


def metrics_of(run: RunTrace) -> Metrics:
    steps = np.diff(run.q, axis=0)
    return Metrics(
        collided=run.collided,
        time_to_target_s=run.time_to_target_s,
        min_clearance=float(np.min(run.clearance)) if run.clearance.size else float("inf"),
        path_length=float(np.sum(np.linalg.norm(steps, axis=1))),
        smoothness=squared_jerk_integral(run.acc, run.dt),
    )
