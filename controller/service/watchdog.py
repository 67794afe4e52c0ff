"""When the service may tell systemd "I am alive" (``WATCHDOG=1``): only while the loop keeps its rate.

A watchdog that is petted by a thread of its own proves only that the thread is alive. The gate pets it
only when the evidence says the *loop* is fine: the last completed cycle is recent, at most a fifth of
the cycles since the previous check overran (jitter is no reason to restart), and the supervisor reports
itself healthy. It is checked several times per ``WatchdogSec`` (default every quarter), so one bad window
(a single VM stall) withholds one pet and nothing happens, while a loop that is stuck or overrunning for
the whole ``WatchdogSec`` stops the pets and systemd restarts the unit (``Restart=on-failure``).

Pure logic, no I/O, any thread: call :meth:`WatchdogGate.check` from a non-real-time thread (the
service's main thread) with the loop's clock.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field


@dataclass
class WatchdogGate:
    interval_s: float
    """``WatchdogSec`` (see :func:`controller.service.sdnotify.watchdog_interval`)."""
    max_cycle_age_s: float = 0.1
    """The loop counts as stalled when its last cycle started longer ago than this."""
    rate_hz: float = 500.0
    """The loop's rate: how many cycles a check window should hold."""
    max_overrun_fraction: float = 0.2
    """Share of a window's cycles that may overrun before the pet is withheld (at least one is always
    tolerated): jitter costs nothing, a loop that misses deadlines all the time is restarted."""
    checks_per_interval: int = 4
    pets: int = 0
    withheld: int = 0
    reason: str = "not checked yet"
    """Why the last check withheld the pet ("" when it petted)."""
    withheld_by: Counter[str] = field(default_factory=Counter)
    """Withheld pets by cause: not_started, stalled, overruns, unhealthy."""
    _next_check: float | None = field(default=None, repr=False)
    _last_overruns: int | None = field(default=None, repr=False)
    _last_check: float | None = field(default=None, repr=False)

    @property
    def check_period_s(self) -> float:
        return self.interval_s / max(2, self.checks_per_interval)

    def due(self, now: float) -> bool:
        return self._next_check is None or now >= self._next_check

    def check(self, now: float, last_cycle_t: float | None, overruns: int, healthy: bool) -> bool:
        """True when ``WATCHDOG=1`` should be sent now; call it as often as you like (it paces itself).

        ``last_cycle_t``: wake-up time of the loop's newest cycle on the same clock as ``now`` (None
        before the first cycle); ``overruns``: the loop's running overrun count; ``healthy``: the
        supervisor's own verdict.
        """
        if not self.due(now):
            return False
        self._next_check = now + self.check_period_s
        window = self.check_period_s if self._last_check is None else max(1e-6, now - self._last_check)
        self._last_check = now
        allowed = max(1, int(self.max_overrun_fraction * self.rate_hz * window))
        new_overruns = 0 if self._last_overruns is None else max(0, overruns - self._last_overruns)
        self._last_overruns = overruns
        if last_cycle_t is None:
            cause, self.reason = "not_started", "the loop has not run a cycle yet"
        elif now - last_cycle_t > self.max_cycle_age_s:
            cause, self.reason = "stalled", f"the loop is stalled (last cycle {now - last_cycle_t:.3f} s ago)"
        elif new_overruns > allowed:
            cause, self.reason = "overruns", f"the loop misses deadlines ({new_overruns} overruns in {window:.2f} s)"
        elif not healthy:
            cause, self.reason = "unhealthy", "the supervisor is not healthy"
        else:
            self.reason = ""
            self.pets += 1
            return True
        self.withheld += 1
        self.withheld_by[cause] += 1
        return False
