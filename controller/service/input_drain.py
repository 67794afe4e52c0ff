"""Draining the command gateway's Zenoh FIFO channels, timed per input: the one loop the thread gateway
(controller/service/remote.py) and the gateway process (controller/service/gateway_child.py) both run.

At most :data:`DRAIN_PER_POLL` inputs of each kind per period, so one flood cannot starve the others; an input
whose handler raises is counted and logged, never fatal; every input's wall and CPU time is kept (the longest
overall and per kind), which is what ``status.gateway`` / ``telemetry/loop.gateway`` report.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)
DRAIN_PER_POLL = 64

#: (channel with ``try_recv()``, handler, kind name)
Handler = tuple[Any, Callable[[Any], None], str]


@dataclass
class InputCost:
    handled: int = 0
    errors: int = 0
    max_s: float = 0.0
    max_cpu_s: float = 0.0
    max_cpu_by: dict[str, float] = field(default_factory=dict)
    last_input: float = -math.inf  # time.monotonic() of the last input handled

    def figures(self) -> dict[str, Any]:
        return {"handled": self.handled, "max_us": round(self.max_s * 1e6, 1),
                "max_cpu_us": round(self.max_cpu_s * 1e6, 1),
                "max_cpu_us_by": {k: round(x * 1e6, 1) for k, x in self.max_cpu_by.items()},
                "errors": self.errors}


def drain(handlers: Iterable[Handler], cost: InputCost, stopped: Callable[[], bool]) -> None:
    """One pass over the channels: what is waiting, bounded per kind, until ``stopped()``."""
    for source, handle, kind in handlers:
        for _ in range(DRAIN_PER_POLL):
            if stopped():
                return
            try:
                item = source.try_recv()
            except Exception as exc:  # noqa: BLE001 - a closed session ends the channel
                log.debug("gateway channel: %s", exc)
                item = None
            if item is None:
                break
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                handle(item)
            except Exception as exc:  # noqa: BLE001 - the gateway must outlive any input
                cost.errors += 1
                log.warning("command gateway: %s", exc)
            dt, dc = time.perf_counter() - t0, time.thread_time() - c0
            cost.last_input = time.monotonic()
            cost.handled += 1
            cost.max_s = max(cost.max_s, dt)
            cost.max_cpu_s = max(cost.max_cpu_s, dc)
            if dc > cost.max_cpu_by.get(kind, 0.0):
                cost.max_cpu_by[kind] = dc
