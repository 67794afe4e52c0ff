"""A progress line for long batches of runs: done (and how many were already on disk), failed, the rate
and the time left. On a terminal it rewrites one line; elsewhere (CI logs, ``nohup``) it prints a line every
``every_s`` seconds and at the end, so a log stays readable."""

from __future__ import annotations

import sys
import time
from typing import TextIO


def _dur(s: float) -> str:
    s = max(0.0, s)
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


class Progress:
    def __init__(self, total: int, resumed: int = 0, *, label: str = "runs", out: TextIO | None = None,
                 every_s: float = 10.0) -> None:
        self.total, self.resumed, self.label = total, resumed, label
        self.done = self.failed = 0
        self.out = out if out is not None else sys.stderr
        self.tty = bool(getattr(self.out, "isatty", lambda: False)())
        self.every_s = every_s
        self.t0 = time.monotonic()
        self._last = -1e9

    def line(self) -> str:
        el = time.monotonic() - self.t0
        finished = self.done + self.failed
        todo = self.total - self.resumed - finished
        parts = [f"{self.resumed + self.done}/{self.total} {self.label} done"]
        if self.resumed:
            parts.append(f"{self.resumed} from an earlier start")
        parts.append(f"{self.failed} failed")
        if finished:
            rate = el / finished
            parts.append(f"{rate:.1f} s/run wall")
            parts.append(f"~{_dur(rate * todo)} left" if todo else f"finished in {_dur(el)}")
        else:
            parts.append(f"{_dur(el)} elapsed")
        return ", ".join(parts)

    def update(self, ok: bool) -> None:
        if ok:
            self.done += 1
        else:
            self.failed += 1
        self.show()

    def show(self, force: bool = False) -> None:
        now = time.monotonic()
        last = self.resumed + self.done + self.failed >= self.total
        if self.tty:
            self.out.write("\r" + self.line() + "\x1b[K" + ("\n" if last else ""))
            self.out.flush()
        elif force or last or now - self._last >= self.every_s:
            self.out.write(self.line() + "\n")
            self.out.flush()
            self._last = now
