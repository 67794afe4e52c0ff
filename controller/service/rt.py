"""Real-time set-up of the loop thread: SCHED_FIFO, mlockall, gc.freeze — each where permitted.

None of these is required to run (a laptop, a container, CI without CAP_SYS_NICE); each failure is a clear
warning and a flag in the returned report, never an exception.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import logging
import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from controller.config import Config

log = logging.getLogger(__name__)

MCL_CURRENT = 1
MCL_FUTURE = 2


@dataclass
class RtReport:
    sched_fifo: bool = False
    priority: int = 0
    memory_locked: bool = False
    gc_frozen: bool = False
    cpus: list[int] = field(default_factory=list)  # the CPUs the thread may run on (after pinning, if any)
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        return {"sched_fifo": self.sched_fifo, "priority": self.priority, "memory_locked": self.memory_locked,
                "gc_frozen": self.gc_frozen, "cpus": list(self.cpus), "warnings": list(self.warnings)}


def pin_cpus(cpus: tuple[int, ...] | list[int]) -> tuple[list[int], str]:
    """Restrict the calling thread (Linux: threads it starts later inherit it) to ``cpus``; empty: leave it.
    Returns the CPUs it may run on and a warning when the request could not be applied."""
    if not hasattr(os, "sched_setaffinity"):
        return [], "CPU affinity is not supported on this platform" if cpus else ""
    why = ""
    if cpus:
        try:
            os.sched_setaffinity(0, set(cpus))
        except (OSError, ValueError) as exc:
            why = f"CPU affinity {sorted(cpus)} refused ({exc}); running on the CPUs the process had"
    return sorted(os.sched_getaffinity(0)), why


def set_fifo(priority: int) -> tuple[bool, str]:
    """SCHED_FIFO for the calling thread (Linux applies it per thread when pid 0 is given)."""
    if priority <= 0:
        return False, "rt_priority = 0: default scheduler by configuration"
    if not hasattr(os, "sched_setscheduler"):
        return False, "SCHED_FIFO not available on this platform"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        return False, f"SCHED_FIFO priority {priority} refused ({exc}); running on the default scheduler " \
                      "— expect more jitter (grant CAP_SYS_NICE or set loop.rt_priority: 0 to silence)"
    return True, ""


def helper_priority(cfg: Config) -> int:
    """SCHED_FIFO priority of the loop process's other GIL-taking threads (telemetry publisher, command
    gateway, perception receiver, the main thread while the loop runs): one below the loop, 0 when the loop
    itself is not real-time. They must not be ordinary threads: one that holds the GIL when another process
    preempts it stalls the loop thread for a whole scheduler timeslice (docs/control.md "GIL"); and they sit
    above every other real-time task on the machine (a simulated CAN hub at 75, simulated boards at 70), for
    the same reason."""
    p = cfg.loop.rt_priority
    return max(1, p - 1) if p > 0 else 0


def quiet_fifo(priority: int, who: str) -> bool:
    """:func:`set_fifo` for a helper thread: a refusal is logged once at INFO (the loop's own refusal is the
    warning that matters)."""
    ok, why = set_fifo(priority)
    if not ok and priority > 0:
        log.info("%s thread: %s", who, why)
    return ok


def current_policy() -> tuple[int, int] | None:
    """(policy, priority) of the calling thread, to restore it after :func:`quiet_fifo`; None if unknown."""
    if not hasattr(os, "sched_getscheduler"):
        return None
    try:
        return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    except OSError:
        return None


def restore_policy(saved: tuple[int, int] | None) -> None:
    if saved is not None and hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, saved[0], os.sched_param(saved[1]))


def lock_memory() -> tuple[bool, str]:
    name = ctypes.util.find_library("c")
    if name is None:
        return False, "mlockall: libc not found"
    libc = ctypes.CDLL(name, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        return False, f"mlockall refused ({os.strerror(err)}); page faults may add latency " \
                      "(raise RLIMIT_MEMLOCK or set loop.lock_memory: false)"
    return True, ""


def prepare_thread(priority: int, lock: bool, freeze_gc: bool = True, quiet: bool = False,
                   cpus: tuple[int, ...] = ()) -> RtReport:
    """Call from the loop thread after start-up allocation is done (``quiet``: refusals logged at INFO).
    ``cpus``: pin the loop thread to these CPUs (an isolated core: docs/deploy.md "CPU isolation")."""
    rep = RtReport()
    rep.cpus, why = pin_cpus(cpus)
    if why:
        rep.warnings.append(why)
    ok, why = set_fifo(priority)
    rep.sched_fifo, rep.priority = ok, priority if ok else 0
    if why and priority > 0:
        rep.warnings.append(why)
    if lock:
        rep.memory_locked, why = lock_memory()
        if why:
            rep.warnings.append(why)
    if freeze_gc:
        gc.collect()
        gc.freeze()
        rep.gc_frozen = True
    for w in rep.warnings:
        log.log(logging.INFO if quiet else logging.WARNING, "%s", w)
    return rep


def restore_thread() -> None:
    """Back to SCHED_OTHER (tests and benchmarks reuse the thread)."""
    if hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    gc.unfreeze()
