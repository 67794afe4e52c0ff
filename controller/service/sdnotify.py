"""systemd's notify protocol (sd_notify(3)) in plain Python: no libsystemd, no extra dependency.

A ``Type=notify`` unit hands the service ``$NOTIFY_SOCKET`` (a filesystem path or, with a leading ``@``,
a Linux abstract socket); each notification is one AF_UNIX datagram of ``KEY=VALUE`` lines. Outside
systemd the variable is unset and every call is a cheap no-op, so the same code runs on a laptop, in CI
and under the service manager. Sends never block and never raise: a notification that cannot be sent is
counted in :attr:`Notifier.failed` (a lost ``WATCHDOG=1`` is what the watchdog is for).
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger(__name__)


def _address(raw: str) -> str | None:
    if raw.startswith("@"):
        return "\0" + raw[1:]  # abstract namespace
    if raw.startswith("/"):
        return raw
    return None  # e.g. vsock:… (VMs): not something a robot PC hands us


def watchdog_interval(env: Mapping[str, str] | None = None) -> float | None:
    """``WatchdogSec`` in seconds as systemd passes it (``$WATCHDOG_USEC``), or None when not watched.

    ``$WATCHDOG_PID``, when set, names the process the watchdog is meant for; a child that inherited the
    environment is not it.
    """
    env = os.environ if env is None else env
    usec, pid = env.get("WATCHDOG_USEC", ""), env.get("WATCHDOG_PID", "")
    try:
        value = int(usec)
    except ValueError:
        return None
    if value <= 0:
        return None
    if pid:
        try:
            if int(pid) != os.getpid():
                return None
        except ValueError:
            return None
    return value / 1e6


class Notifier:
    """``ready()``, ``watchdog()``, ``status(text)``, ``stopping()`` towards the service manager."""

    def __init__(self, address: str | None = None, env: Mapping[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        raw = address if address is not None else env.get("NOTIFY_SOCKET", "")
        self.address = _address(raw) if raw else None
        if raw and self.address is None:
            log.warning("NOTIFY_SOCKET=%r: unsupported address, systemd notifications disabled", raw)
        self.sent = 0
        self.failed = 0
        self._sock: socket.socket | None = None
        if self.address is not None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, *fields: str) -> bool:
        """Send ``KEY=VALUE`` fields as one datagram; True when the manager got it (False when disabled)."""
        if self._sock is None or self.address is None:
            return False
        try:
            self._sock.sendto("\n".join(fields).encode(), self.address)
        except OSError as exc:  # no listener, queue full (EAGAIN), socket gone
            self.failed += 1
            if self.failed <= 3:
                log.warning("sd_notify %s failed: %s", fields[0].split("=", 1)[0] if fields else "", exc)
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        """Start-up is complete (the boards answer and the loop runs): systemd moves the unit to active."""
        return self.notify("READY=1", *((f"STATUS={_line(status)}",) if status else ()))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        """One line shown by ``systemctl status``."""
        return self.notify(f"STATUS={_line(text)}")

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1", *((f"STATUS={_line(status)}",) if status else ()))

    def extend_timeout(self, seconds: float) -> bool:
        """Ask for more start-up/shut-down time (``EXTEND_TIMEOUT_USEC``), e.g. while waiting for boards."""
        return self.notify(f"EXTEND_TIMEOUT_USEC={max(0, int(seconds * 1e6))}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _line(text: str) -> str:
    return " ".join(str(text).split())  # a newline would start a new KEY=VALUE field
