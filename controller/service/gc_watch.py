"""Every garbage collection of the loop's process, timed: a collection holds the GIL for as long as it
scans, on whichever thread happened to allocate, so a long one is a loop stall that no scheduling policy
prevents (docs/control.md "Garbage collection"). Counted per generation, with the longest pause and how many
ran on the loop thread itself, for ``status.gc`` and ``softarm bench loop``."""

from __future__ import annotations

import gc
import threading
import time
from typing import Any


class GcWatch:
    """``gc.callbacks`` hook; :meth:`install` once, :meth:`remove` at shutdown."""

    def __init__(self) -> None:
        self.collections = [0, 0, 0]
        self.max_ms = [0.0, 0.0, 0.0]
        self.total_ms = 0.0
        self.collected = 0
        self.on_loop = 0
        self.on_loop_max_ms = 0.0
        self.loop_ident: int | None = None
        self._t0 = 0.0

    def _callback(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":  # collections never nest: one start time is enough
            self._t0 = time.perf_counter()
            return
        ms = (time.perf_counter() - self._t0) * 1e3
        g = int(info.get("generation", 0))
        g = g if 0 <= g <= 2 else 2
        self.collections[g] += 1
        self.max_ms[g] = max(self.max_ms[g], ms)
        self.total_ms += ms
        self.collected += int(info.get("collected", 0))
        if self.loop_ident is not None and threading.get_ident() == self.loop_ident:
            self.on_loop += 1
            self.on_loop_max_ms = max(self.on_loop_max_ms, ms)

    def install(self) -> GcWatch:
        if self._callback not in gc.callbacks:
            gc.callbacks.append(self._callback)
        return self

    def remove(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)

    def as_dict(self) -> dict[str, Any]:
        return {"enabled": gc.isenabled(), "collections": list(self.collections),
                "max_ms": [round(m, 3) for m in self.max_ms], "total_ms": round(self.total_ms, 3),
                "collected": self.collected, "on_loop_thread": self.on_loop,
                "on_loop_thread_max_ms": round(self.on_loop_max_ms, 3), "pending": list(gc.get_count())}
