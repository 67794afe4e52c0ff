"""The fixed-rate loop driver: absolute deadlines, skip-ahead on overrun, per-cycle statistics.

Deadlines are absolute (``next += period``) so rounding never accumulates into drift. When a cycle ends
after the next deadline (a slow cycle or a VM stall) the missed deadlines are counted and skipped: the loop
resumes on the grid at the first deadline still in the future — never a burst of catch-up cycles, which
would hammer the valves with stale commands. Statistics go into preallocated numpy ring buffers (one
float store per quantity per cycle); percentiles are computed on demand by a non-real-time reader.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.service.clock import Clock


@dataclass(frozen=True)
class Percentiles:
    p50: float
    p99: float
    p999: float
    max: float

    def as_dict(self, scale: float = 1.0, ndigits: int = 2) -> dict[str, float]:
        return {k: round(v * scale, ndigits) for k, v in
                (("p50", self.p50), ("p99", self.p99), ("p999", self.p999), ("max", self.max))}


_QUANTILES = np.true_divide(np.array([50.0, 99.0, 99.9]), 100)


def percentiles(x: np.ndarray) -> Percentiles:
    """p50 / p99 / p99.9 / max, equal to the bit to ``np.percentile`` (linear interpolation; NaN if any value is
    NaN) but from one sort: ``np.percentile``'s multi-point selection costs 3-4x a sort of the 65 536-cycle ring,
    and this runs once a second in the loop's process, on a thread that preempts the simulated boards
    (1.1 -> 0.33 ms of CPU per ring; tests/test_loop_timing.py compares with numpy)."""
    if x.size == 0:
        return Percentiles(0.0, 0.0, 0.0, 0.0)
    return percentiles_of_sorted(np.sort(x, axis=None))


def percentiles_of_sorted(s: np.ndarray) -> Percentiles:
    """:func:`percentiles` of an already ascending 1-D array (e.g. one column of a column-wise sort)."""
    if s.size == 0:
        return Percentiles(0.0, 0.0, 0.0, 0.0)
    if np.isnan(s[-1]):  # NaN sorts last; numpy's percentile of anything with a NaN is NaN
        return Percentiles(math.nan, math.nan, math.nan, math.nan)
    vi = (s.size - 1) * _QUANTILES
    prev = np.floor(vi)
    gamma = vi - prev
    lo = prev.astype(np.intp)
    a, b = s[lo], s[np.minimum(lo + 1, s.size - 1)]
    d = b - a
    p = a + d * gamma  # numpy's _lerp: from the nearer end
    np.subtract(b, d * (1 - gamma), out=p, where=gamma >= 0.5)
    return Percentiles(float(p[0]), float(p[1]), float(p[2]), float(s[-1]))


class LoopStats:
    """Ring buffers of the last ``capacity`` cycles plus running counters (seconds everywhere)."""

    def __init__(self, rate_hz: float, capacity: int = 1 << 16) -> None:
        self.rate_hz = rate_hz
        self.capacity = capacity
        self.lateness = np.zeros(capacity)
        self.compute = np.zeros(capacity)
        self.period = np.zeros(capacity)
        self.cycles = 0
        self.overruns = 0           # cycles that ended after the next deadline
        self.missed_periods = 0     # deadlines skipped by skip-ahead
        self.consecutive_overruns = 0
        self.max_lateness = 0.0
        self.started_at: float | None = None
        self.last_wake: float | None = None
        self.phases: Any = None  # a CyclePhases the loop body fills (the service's), reported with the rest

    def record(self, wake: float, lateness: float, compute: float) -> None:
        i = self.cycles % self.capacity
        self.lateness[i] = lateness
        self.compute[i] = compute
        self.period[i] = wake - self.last_wake if self.last_wake is not None else 1.0 / self.rate_hz
        if self.started_at is None:
            self.started_at = wake
        self.last_wake = wake
        if lateness > self.max_lateness:
            self.max_lateness = lateness
        self.cycles += 1

    def record_overrun(self, missed: int) -> None:
        self.overruns += 1
        self.missed_periods += missed
        self.consecutive_overruns += 1

    def record_on_time(self) -> None:
        self.consecutive_overruns = 0

    def _window(self, buf: np.ndarray) -> np.ndarray:
        n = min(self.cycles, self.capacity)
        return buf[:n].copy()

    def summary(self) -> dict[str, object]:
        """The figures of ``summary.json``/telemetry: µs, over the ring window (counters are totals)."""
        n = min(self.cycles, self.capacity)  # the sort is the copy: the loop may write the ring meanwhile
        lat, comp, per = np.sort(self.lateness[:n]), np.sort(self.compute[:n]), np.sort(self.period[:n])
        elapsed = (self.last_wake - self.started_at) if self.last_wake is not None and self.started_at else 0.0
        return {
            "rate_hz": self.rate_hz,
            "cycles": self.cycles,
            "window": int(lat.size),
            "lateness_us": percentiles_of_sorted(lat).as_dict(1e6),
            "compute_us": percentiles_of_sorted(comp).as_dict(1e6),
            "period_us": percentiles_of_sorted(per).as_dict(1e6),
            "overruns": self.overruns,
            "missed_periods": self.missed_periods,
            "overruns_per_min": round(self.overruns / elapsed * 60.0, 3) if elapsed > 0 else 0.0,
            **(self.phases.summary(1.0 / self.rate_hz) if self.phases is not None else {}),
        }


class FixedRateLoop:
    """Calls ``body(now)`` once per period on ``clock`` until stopped, a duration passes or ``max_cycles``."""

    def __init__(self, body: Callable[[float], None], clock: Clock, rate_hz: float,
                 stats: LoopStats | None = None) -> None:
        self.body = body
        self.clock = clock
        self.period = 1.0 / rate_hz
        self.stats = stats if stats is not None else LoopStats(rate_hz)
        self.stop_event = threading.Event()
        self.wakes: list[float] | None = None  # tests may set a list to record wake-up times

    def stop(self) -> None:
        self.stop_event.set()

    def run(self, duration: float | None = None, max_cycles: int | None = None) -> None:
        clock, period, stats, body = self.clock, self.period, self.stats, self.body
        start = clock.now()
        nxt = start + period
        end_at = start + duration if duration is not None else None
        n = 0
        while not self.stop_event.is_set():
            if end_at is not None and nxt > end_at:
                break
            if max_cycles is not None and n >= max_cycles:
                break
            clock.sleep_until(nxt)
            wake = clock.now()
            if self.wakes is not None:
                self.wakes.append(wake)
            body(wake)
            done = clock.now()
            stats.record(wake, wake - nxt, done - wake)
            nxt += period
            if done > nxt:
                missed = int((done - nxt) // period) + 1
                nxt += missed * period
                stats.record_overrun(missed)
            else:
                stats.record_on_time()
            n += 1
