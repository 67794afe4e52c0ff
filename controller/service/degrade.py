"""A loop that cannot keep its rate slows the arm down before anything faults.

Each overrun cycle still runs in full on the newest feedback and sends consistent setpoints (the loop skips
missed deadlines, never bursts to catch up), so the boards' watchdog stays fed. What a late loop loses is
control bandwidth: the same gains over a longer, irregular period. So when ``loop.degrade_overruns``
overruns fall within ``loop.degrade_window_s``, the service is *degraded*: the reference's speed limits are
scaled by ``loop.degrade_speed_scale`` (the tracking error a late cycle lets grow shrinks with it); a whole
window without overruns ends it. The fault stays where it was: ``loop.overrun_fault_count`` consecutive
overruns, or feedback older than ``boards.feedback_timeout_ms`` (docs/supervisor.md "Overruns").
"""

from __future__ import annotations

from collections import deque


class LoopDegrade:
    """Overrun times over a sliding window; :meth:`update` says when the degraded flag changes."""

    def __init__(self, overruns: int, window_s: float) -> None:
        self.overruns = overruns
        self.window_s = window_s
        self._times: deque[float] = deque(maxlen=max(1, overruns))
        self._seen = 0
        self.degraded = False
        self.episodes = 0

    def update(self, now: float, total_overruns: int) -> bool:
        """Feed the loop's running overrun count; True when ``degraded`` changed in this call."""
        if total_overruns > self._seen:
            for _ in range(min(total_overruns - self._seen, self._times.maxlen or 1)):
                self._times.append(now)
            self._seen = total_overruns
        recent = len(self._times) >= self.overruns and now - self._times[0] <= self.window_s
        quiet = not self._times or now - self._times[-1] > self.window_s
        if not self.degraded and recent:
            self.degraded = True
            self.episodes += 1
            return True
        if self.degraded and quiet:
            self.degraded = False
            return True
        return False
