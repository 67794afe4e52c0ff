"""Where a cycle's time goes: per-phase durations and the time the loop thread was off the CPU.

``ControllerService.cycle`` marks its phase boundaries; each mark is one ``perf_counter`` and one store into
a preallocated ring (no allocation, ~0.2 µs). Per cycle it also reads the thread's CPU clock twice: the
difference between the cycle's wall time and the CPU time the loop thread got is time it *wanted* to run
and did not — waiting for the GIL (another thread of this process held it), preempted by another process,
or blocked in a system call. CPython has no GIL-wait counter, so this is the measurable upper bound of the
GIL's share; with perception in its own process the GIL part of it is what the telemetry publisher and the
Zenoh callbacks still cost. Percentiles are computed on demand by a non-real-time reader.

Where Linux offers it (``/proc/thread-self/schedstat``: the thread's time *runnable but not running*, read
with one ``pread`` of a kept-open descriptor, ~2 µs), that off-CPU time is split: **preempted** (the
scheduler ran something else — a higher-priority task, an interrupt, RT throttling) and the rest,
**blocked** (asleep while the cycle ran: the GIL, a blocking system call, or the hypervisor taking the vCPU,
which the guest does not see as runqueue time). The same counter between two cycles says how much of the
wake-up lateness was the scheduler (``wake_runqueue``).
"""

from __future__ import annotations

import contextlib
import math
import os
import time
import weakref

import numpy as np

from controller.service.loop import percentiles, percentiles_of_sorted

#: the phases of ``ControllerService.cycle``, in order
PHASES = ("sync", "poll", "supervise", "control", "send", "record")
#: histogram bin edges (µs): everything under 1 µs, log-spaced bins to 100 ms, everything beyond
HIST_EDGES_US = np.concatenate([[0.0], np.logspace(0.0, 5.0, 41), [np.inf]])


def _close_quietly(fd: int) -> None:
    with contextlib.suppress(OSError):
        os.close(fd)


class CyclePhases:
    """Ring buffers of the last ``capacity`` cycles: seconds per phase and off-CPU seconds per cycle."""

    def __init__(self, capacity: int = 1 << 15) -> None:
        self.capacity = capacity
        self.durations = np.zeros((capacity, len(PHASES)))
        self.off_cpu = np.zeros(capacity)
        self.preempted = np.zeros(capacity)  # runqueue wait inside the cycle (s); NaN: not measurable here
        self.wake_runqueue = np.zeros(capacity)  # runqueue wait since the previous cycle ended (s)
        self.cycles = 0
        # the slowest cycle so far, whole: when (loop clock, seconds since start of the ring), its wall time,
        # each phase and the off-CPU part — what a fault's post-mortem needs, which percentiles cannot give
        self.worst_wall = 0.0
        self.worst_at = 0
        self.worst_row = np.zeros(len(PHASES))
        self.worst_off_cpu = 0.0
        self.worst_preempted = 0.0
        self._hist_cache: tuple[float, dict[str, object]] | None = None
        self._fd = -2  # /proc/thread-self/schedstat of the thread that calls begin(); -2 not yet, -1 none
        self._rq0 = 0
        self._rq_end = -1
        self._row = 0
        self._last = 0.0
        self._t0 = 0.0
        self._cpu0 = 0.0

    def _runqueue_ns(self) -> int:
        """The calling thread's cumulative runqueue wait (ns); -1 where it cannot be read."""
        fd = self._fd
        if fd == -2:
            try:
                fd = self._fd = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
            except OSError:
                fd = self._fd = -1
            else:
                self._finalizer = weakref.finalize(self, _close_quietly, fd)  # services are not always closed
        if fd < 0:
            return -1
        try:
            return int(os.pread(fd, 64, 0).split()[1])
        except (OSError, IndexError, ValueError):
            return -1

    def begin(self) -> None:
        row = self._row = self.cycles % self.capacity
        self.durations[row] = 0.0
        rq = self._rq0 = self._runqueue_ns()
        self.wake_runqueue[row] = (rq - self._rq_end) * 1e-9 if rq >= 0 and self._rq_end >= 0 else math.nan
        self._cpu0 = time.thread_time()
        self._t0 = self._last = time.perf_counter()

    def mark(self, phase: int) -> None:
        """End of phase ``phase`` (an index into PHASES); a skipped phase keeps 0 for this cycle."""
        t = time.perf_counter()
        self.durations[self._row, phase] = t - self._last
        self._last = t

    def end(self) -> None:
        wall = time.perf_counter() - self._t0
        cpu = time.thread_time() - self._cpu0
        off = self.off_cpu[self._row] = wall - cpu if wall > cpu else 0.0
        rq = self._rq_end = self._runqueue_ns()
        pre = self.preempted[self._row] = (rq - self._rq0) * 1e-9 if rq >= 0 and self._rq0 >= 0 else math.nan
        if wall > self.worst_wall:
            self.worst_wall, self.worst_at, self.worst_off_cpu, self.worst_preempted = wall, self.cycles, off, pre
            self.worst_row[:] = self.durations[self._row]
        self.cycles += 1

    def close(self) -> None:
        if self._fd >= 0:
            self._finalizer()
        self._fd = -2

    def histograms(self, max_age_s: float = 0.0) -> dict[str, object]:
        """Counts per log-spaced bin (:data:`HIST_EDGES_US`) of each phase and of the off-CPU time over the
        ring window: the shape of the tail, which three percentiles hide (status and ``softarm bench loop``,
        not the 1 Hz telemetry)."""
        cached = self._hist_cache
        if cached is not None and max_age_s > 0.0 and time.monotonic() - cached[0] <= max_age_s:
            return cached[1]  # a status build reusing the last second's (8 sorts of the ring each otherwise)
        n = min(self.cycles, self.capacity)
        d = self.durations[:n] * 1e6
        out: dict[str, object] = {"edges_us": [round(float(e), 2) for e in HIST_EDGES_US[:-1]] + ["inf"]}
        for k, name in enumerate(PHASES):
            out[name] = np.histogram(d[:, k], HIST_EDGES_US)[0].tolist()
        out["off_cpu"] = np.histogram(self.off_cpu[:n] * 1e6, HIST_EDGES_US)[0].tolist()
        pre = self.preempted[:n]
        if n and not np.isnan(pre).all():
            out["preempted"] = np.histogram(np.nan_to_num(pre) * 1e6, HIST_EDGES_US)[0].tolist()
        self._hist_cache = (time.monotonic(), out)
        return out

    def slow_cycles(self, threshold_s: float) -> dict[str, int]:
        """Cycles of the ring window whose wall time exceeded ``threshold_s``, by what took most of it:
        ``off_cpu_preempted`` / ``off_cpu_blocked`` when the thread was off the CPU for over half of it
        (preempted: the scheduler ran something else; blocked: the GIL, a system call or the hypervisor),
        else the phase that ran longest on the CPU (``on_cpu_<phase>``) — the question behind an overrun."""
        n = min(self.cycles, self.capacity)
        d = self.durations[:n]
        wall = d.sum(axis=1)
        slow = wall > threshold_s
        d, wall, off, pre = d[slow], wall[slow], self.off_cpu[:n][slow], self.preempted[:n][slow]
        away = off > 0.5 * wall
        by_pre = away & (pre > 0.5 * off)  # NaN (not measurable) compares False: counted as blocked
        out: dict[str, int] = {"cycles": int(wall.size)}
        counts = {"off_cpu_preempted": int(by_pre.sum()), "off_cpu_blocked": int((away & ~by_pre).sum())}
        top = np.argmax(d[~away], axis=1) if d.size else np.zeros(0, dtype=int)
        for k, name in enumerate(PHASES):
            counts["on_cpu_" + name] = int(np.count_nonzero(top == k))
        out.update({k: v for k, v in counts.items() if v})
        return out

    def summary(self, period_s: float | None = None) -> dict[str, object]:
        """µs percentiles per phase and of the off-CPU time, over the ring window; with ``period_s``, also the
        cycles longer than half a period by cause (:meth:`slow_cycles`)."""
        n = min(self.cycles, self.capacity)
        cols = np.sort(self.durations[:n], axis=0)  # every phase's column sorted in one call (and copied)
        off = self.off_cpu[:n].copy()
        pre, wake = self.preempted[:n], self.wake_runqueue[:n]
        measured = n > 0 and not np.isnan(pre).all()
        out: dict[str, object] = {
            "phases_us": {name: percentiles_of_sorted(cols[:, k]).as_dict(1e6) for k, name in enumerate(PHASES)},
            "off_cpu_us": percentiles(off).as_dict(1e6),
            "phase_window": n,
            "worst_cycle": {"cycle": self.worst_at, "wall_us": round(self.worst_wall * 1e6, 1),
                            "off_cpu_us": round(self.worst_off_cpu * 1e6, 1),
                            "preempted_us": None if math.isnan(self.worst_preempted)
                            else round(self.worst_preempted * 1e6, 1),
                            "phases_us": {name: round(float(self.worst_row[k]) * 1e6, 1)
                                          for k, name in enumerate(PHASES)}},
        }
        if measured:  # the off-CPU time split (module docstring); None where schedstat is not available
            p = np.nan_to_num(pre)
            out["preempted_us"] = percentiles(p).as_dict(1e6)
            out["blocked_us"] = percentiles(np.maximum(off - p, 0.0)).as_dict(1e6)
            out["wake_runqueue_us"] = percentiles(np.nan_to_num(wake)).as_dict(1e6)
        if period_s is not None:
            out["slow_cycles"] = self.slow_cycles(0.5 * period_s)
        return out
