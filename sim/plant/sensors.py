"""Encoders and pressure sensors: quantisation, seeded noise and injectable faults.

Every channel has its own random stream (spawned from one seed), so a channel's noise sequence depends only
on the seed and on how often that channel was read, not on the order other channels were read in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SensorFault:
    """An injected sensor fault: ``stuck`` holds the last reported value; ``noise_std`` adds Gaussian noise."""

    stuck: bool = False
    noise_std: float = 0.0

    @classmethod
    def stuck_at_last(cls) -> SensorFault:
        return cls(stuck=True)

    @classmethod
    def noisy(cls, std: float) -> SensorFault:
        if not std >= 0.0:
            raise ValueError(f"noise std must be >= 0, got {std}")
        return cls(noise_std=std)


NO_FAULT = SensorFault()


class SensorChannel:
    """One measured quantity: value = quantise(true + base noise + fault noise), or the held value if stuck."""

    def __init__(self, rng: np.random.Generator, noise_std: float, resolution: float = 0.0) -> None:
        self._rng = rng
        self._std = noise_std
        self._res = resolution
        self.fault = NO_FAULT
        self._last: float | None = None
        self._held: float | None = None

    def set_fault(self, fault: SensorFault | None, true_value: float) -> None:
        self.fault = fault or NO_FAULT
        if self.fault.stuck:
            # Hold what the reader last saw; if it never read, what it would have read now.
            self._held = self._last if self._last is not None else self._measure(true_value)
        else:
            self._held = None

    def _measure(self, true_value: float) -> float:
        v = true_value
        std = math.hypot(self._std, self.fault.noise_std)
        if std > 0.0:
            v += std * float(self._rng.standard_normal())
        if self._res > 0.0:
            v = round(v / self._res) * self._res
        return v

    def read(self, true_value: float) -> float:
        v = self._held if self._held is not None else self._measure(true_value)
        self._last = v
        return v


def spawn_rngs(seed: int, n: int) -> list[np.random.Generator]:
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]
