"""The C-Force interface the loop calls every cycle, and the pieces every variant shares."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from controller.perception.cobstacle import CObstacleSnapshot

FloatArray = NDArray[np.float64]


class CForce(Protocol):
    """F_R(snapshot, q, qd, t) per joint; zeros when there is no snapshot or it is empty.

    Stateful variants keep their snapshot history inside and do per-snapshot work once per new
    snapshot (keyed by ``(seq, stamp)``); ``prepare`` lets a caller do that work off the loop thread.
    """

    name: str

    def __call__(self, snapshot: CObstacleSnapshot | None, q: FloatArray, qd: FloatArray, t: float) -> FloatArray:
        ...

    def prepare(self, snapshot: CObstacleSnapshot) -> None:
        ...

    def reset(self) -> None:
        ...


def snapshot_key(s: CObstacleSnapshot) -> tuple[int, float]:
    """Identity of a perception update: producers that leave ``seq`` at 0 still change ``stamp``."""
    return (s.seq, s.stamp)


def force_limits(max_force_nm: tuple[float, ...] | FloatArray, n: int) -> FloatArray:
    """Per-joint clamp for an N-joint C-space: the first N configured values, the last one repeated."""
    lim = np.asarray(max_force_nm, dtype=float).ravel()
    if lim.size == 0:
        return np.full(n, np.inf)
    if lim.size >= n:
        return lim[:n].copy()
    return np.concatenate([lim, np.full(n - lim.size, lim[-1])])


def clamp(f: FloatArray, limits: FloatArray) -> FloatArray:
    """|f_j| <= limits_j (np.minimum/maximum: np.clip costs twice as much per call)."""
    return np.minimum(np.maximum(f, -limits), limits)


class Limits:
    """The per-joint clamp, built once per C-space dimension."""

    def __init__(self, max_force_nm: tuple[float, ...] | FloatArray) -> None:
        self._max = tuple(float(v) for v in np.asarray(max_force_nm, dtype=float).ravel())
        self._by_n: dict[int, FloatArray] = {}

    def __call__(self, n: int) -> FloatArray:
        lim = self._by_n.get(n)
        if lim is None:
            lim = self._by_n[n] = force_limits(self._max, n)
        return lim


class NoCForce:
    """method 'none': the free-motion controller alone."""

    name = "none"

    def __call__(self, snapshot: CObstacleSnapshot | None, q: FloatArray, qd: FloatArray, t: float) -> FloatArray:
        return np.zeros(np.shape(q))

    def prepare(self, snapshot: CObstacleSnapshot) -> None:
        return None

    def reset(self) -> None:
        return None
