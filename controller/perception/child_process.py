"""Helper processes of the service (perception, the command gateway): how they are put on the ordinary
scheduler and how they are ended. Kept light (no numpy, no perception imports): the gateway process imports
it too."""

from __future__ import annotations

import contextlib
import os
from typing import Any


def stop_child(proc: Any, conn: Any, grace_s: float) -> None:
    """End a spawned helper process (perception, controller/perception/process.py; the command gateway,
    controller/service/gateway.py):
    ``q`` on its pipe, ``grace_s`` to leave by itself, then SIGTERM, then SIGKILL; the pipe closed."""
    if proc is None:
        return
    with contextlib.suppress(Exception):
        conn.send_bytes(b"q")
    proc.join(timeout=grace_s)
    if proc.is_alive():
        proc.terminate()
        proc.join(timeout=2.0)
    if proc.is_alive():
        proc.kill()
        proc.join(timeout=2.0)
    with contextlib.suppress(Exception):
        conn.close()


def ordinary_scheduling() -> str:
    """The calling process back on SCHED_OTHER: a helper process spawned from a SCHED_FIFO thread (a restart
    from its receiver thread) inherits the policy, and its work must never preempt the loop (lowering it
    needs no privilege). Returns why it could not, or ``""``."""
    if hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError as exc:
            return str(exc)
    return ""
