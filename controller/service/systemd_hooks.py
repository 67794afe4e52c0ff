"""What the service tells systemd, in one object the service's main thread ticks (never the loop thread).

``READY=1`` once the boards answer and the loop runs (the supervisor has left ``init`` and
``waiting_for_boards`` and cycles are counted), ``STATUS=`` whenever the state or reason changes,
``WATCHDOG=1`` as :class:`~controller.service.watchdog.WatchdogGate` allows, ``STOPPING=1`` on shutdown. Outside
systemd every call is a no-op (``Notifier`` without ``$NOTIFY_SOCKET``).
"""

from __future__ import annotations

import time
from typing import Any

from controller.service.sdnotify import Notifier, watchdog_interval
from controller.service.watchdog import WatchdogGate

NOT_READY_STATES = ("init", "waiting_for_boards")


class SystemdHooks:
    def __init__(self, notifier: Notifier | None = None, gate: WatchdogGate | None = None) -> None:
        self.notifier = notifier if notifier is not None else Notifier()
        interval = watchdog_interval()
        self.gate = gate if gate is not None else (WatchdogGate(interval) if interval else None)
        self.ready = False
        self._status = ""

    def tick(self, now: float, state: str, reason: str, cycles: int, last_cycle_t: float | None,
             overruns: int, healthy: bool = True) -> None:
        """Call every ~0.1 s with the loop's clock (``now``, ``last_cycle_t``) and the supervisor's view."""
        if not self.notifier.enabled:
            return
        text = f"{state}" + (f" ({reason})" if reason else "") + f"; {cycles} cycles, {overruns} overruns"
        if not self.ready and state not in NOT_READY_STATES and cycles > 0:
            self.ready = True
            self.notifier.ready(text)
            self._status = text
        elif text.split(";")[0] != self._status.split(";")[0]:
            self.notifier.status(text)
            self._status = text
        if self.ready and self.gate is not None and self.gate.check(now, last_cycle_t, overruns, healthy):
            self.notifier.watchdog()

    def tick_service(self, service: Any, now: float | None = None, healthy: bool = True) -> None:
        """:meth:`tick` from a ``ControllerService`` (``now``: the loop's clock, ``WallClock`` = monotonic)."""
        st = service.stats
        if self.gate is not None:
            self.gate.rate_hz = float(service.rate_hz)
        self.tick(time.monotonic() if now is None else now, str(service.supervisor.state.value),
                  str(service.supervisor.reason), int(st.cycles), st.last_wake, int(st.overruns), healthy)

    def stopping(self, text: str = "stopping: valves to safe pressures") -> None:
        self.notifier.stopping(text)
