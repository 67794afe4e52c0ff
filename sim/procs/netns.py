"""A throw-away network namespace with multicast on its loopback, for udp_multicast runs
(docs/design.md#buses-on-one-host).

Only as root. ``udp_multicast`` must never be used outside such a namespace; Zenoh inside it uses
``tcp/127.0.0.1`` (the namespace's own loopback).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any


def netns_problem() -> str | None:
    """Why a namespace cannot be made here (None if it can)."""
    if os.geteuid() != 0:
        return "needs root to create a network namespace (ip netns add)"
    if shutil.which("ip") is None:
        return "needs the 'ip' tool (iproute2) to create a network namespace"
    return None


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@contextmanager
def multicast_netns(prefix: str = "softarm") -> Iterator[str]:
    name = f"{prefix}-{uuid.uuid4().hex[:8]}"
    _ip("netns", "add", name)
    try:
        _ip("-n", name, "link", "set", "lo", "up")
        _ip("-n", name, "link", "set", "lo", "multicast", "on")
        _ip("-n", name, "route", "add", "224.0.0.0/4", "dev", "lo")
        yield name
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)


def stop_processes(procs: Sequence[subprocess.Popen[Any]], grace_s: float = 5.0) -> None:
    """SIGTERM every process still running, SIGKILL one that outlives ``grace_s``: never leave one behind."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(grace_s)
            except subprocess.TimeoutExpired:
                p.kill()


def in_netns(name: str, argv: Sequence[str]) -> list[str]:
    return ["ip", "netns", "exec", name, *argv]


def fifo_prefix(priority: int) -> list[str]:
    """``chrt -f PRIORITY`` when it works here (root with CAP_SYS_NICE), else nothing: the simulated boards
    stand in for hardware with its own CPU, so a loaded host should not make them miss their watchdog."""
    if shutil.which("chrt") is None:
        return []
    try:
        ok = subprocess.run(["chrt", "-f", str(priority), "true"], capture_output=True, timeout=5).returncode == 0
    except (OSError, subprocess.SubprocessError):
        ok = False
    return ["chrt", "-f", str(priority)] if ok else []
