"""Clocks the loop runs on: wall-clock time for the service, simulated time for lock-step runs.

The loop body never reads time itself; it is handed ``now`` by whoever drives it, so the same code runs
against real boards at 500 Hz or against the plant on simulated time, faster than real time.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on this clock's monotonic time base."""
        ...

    def sleep_until(self, deadline: float) -> None:
        """Return at (or as soon as possible after) ``deadline``."""
        ...


class WallClock:
    """``time.monotonic`` (CLOCK_MONOTONIC, ns resolution on Linux — the base perception and the simulated
    boards stamp with too, so snapshot ages are meaningful); sleeps to ``spin_s`` before the deadline and
    busy-waits the rest.

    A plain sleep wakes ~90 µs late on this VM (p99 ~220 µs); spinning the last 100-200 µs buys
    single-digit microsecond lateness for one core's worth of busy-waiting per cycle tail
    (docs/design.md#real-time-loop).
    """

    def __init__(self, spin_s: float = 200e-6) -> None:
        self.spin_s = max(0.0, spin_s)

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline: float) -> None:
        remaining = deadline - time.monotonic() - self.spin_s
        if remaining > 0:
            time.sleep(remaining)
        while time.monotonic() < deadline:
            pass


class SimClock:
    """Simulated time: ``sleep_until`` jumps there at once (the plant is stepped by the lock-step runner)."""

    def __init__(self, start: float = 0.0) -> None:
        self.t = start

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline: float) -> None:
        if deadline > self.t:
            self.t = deadline

    def advance(self, dt: float) -> None:
        """Time passing inside a cycle (a fake stall in tests)."""
        self.t += dt
