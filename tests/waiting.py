"""Polling a condition with a deadline, for the tests that wait on other processes or threads."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_for(cond: Callable[[], bool], timeout: float, poll_s: float = 0.1) -> bool:
    """True as soon as ``cond()`` is; after ``timeout`` seconds, its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(poll_s)
    return cond()
