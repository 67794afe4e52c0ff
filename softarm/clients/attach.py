"""Which Zenoh endpoints a client (monitor, record, foxglove) connects to, and why — said to the user.

Order: ``--connect`` as given; else the ``zenoh.connect`` of an explicit ``--config``; else what a running
``softarm demo`` / ``softarm controller`` announced in its run file (drivers/zenoh_announce.py); else the
built-in ``zenoh.connect`` (``tcp/127.0.0.1:7447``, where a zenohd router or a controller listening there
would be). When nothing arrives, :func:`silence_hint` says whether anything listens at those endpoints.
"""

from __future__ import annotations

import contextlib
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers.zenoh_announce import discover


@dataclass(frozen=True)
class Attach:
    endpoints: tuple[str, ...]
    why: str
    config_file: str | None = None
    """A Zenoh JSON5 file with the credentials a run file names (the demo's viewer identity), if any."""

    def zenoh_config(self, cfg: Any, override: str | None = None) -> str | None:
        """The Zenoh config file to open the session with: an explicit one, the run file's, the config's."""
        return override or self.config_file or cfg.zenoh.config_file or None

    def describe(self) -> str:
        return f"connecting to {', '.join(self.endpoints) or '(no endpoints)'} ({self.why})"

    def line(self, who: str) -> str:
        return f"{who}: {self.describe()}"


def resolve(connect: list[str] | None, config_path: str | None, cfg: Any) -> Attach:
    """The endpoints to connect to and the reason, in the order of the module docstring."""
    if connect:
        return Attach(tuple(connect), "from --connect")
    if config_path:
        return Attach(tuple(cfg.zenoh.connect), f"zenoh.connect of {config_path}")
    found = discover(cfg.zenoh.robot)
    if found.live:
        creds = next((str(d["zenoh_config_file"]) for d in found.chosen
                      if isinstance(d.get("zenoh_config_file"), str) and Path(d["zenoh_config_file"]).is_file()), None)
        return Attach(tuple(found.endpoints), found.describe() + ("; its viewer credentials" if creds else ""), creds)
    stale = f"; ignored {len(found.skipped)} stale run file(s)" if found.skipped else ""
    return Attach(tuple(cfg.zenoh.connect),
                  f"the built-in zenoh.connect: {found.describe()}{stale}; start `softarm demo`, or pass "
                  "--connect EP")


def _tcp_open(ep: str, timeout: float = 0.3) -> bool | None:
    """Whether a ``tcp/HOST:PORT`` endpoint accepts connections (None: not a tcp endpoint)."""
    proto, _, addr = ep.partition("/")
    if proto != "tcp" or ":" not in addr:
        return None
    host, _, port = addr.rpartition(":")
    host = host.strip("[]")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


def silence_hint(att: Attach, robot: str, waited_s: float) -> str:
    """Why nothing arrived yet, as far as can be told from here."""
    closed = [ep for ep in att.endpoints if _tcp_open(ep) is False]
    opened = [ep for ep in att.endpoints if ep not in closed]
    msg = f"nothing on softarm/{robot}/... after {waited_s:.0f} s"
    if closed and not opened:
        return (f"{msg}: nothing listens on {', '.join(closed)} — is `softarm demo` or the controller running "
                "(with zenoh.listen there)? Otherwise pass --connect EP")
    if closed:
        msg += f" (nothing listens on {', '.join(closed)})"
    return (f"{msg}: connected to {', '.join(opened)} but no telemetry for robot '{robot}' — is the "
            "controller's telemetry on, and is the robot name the same (--robot)?")


def close_quietly(*things: Any) -> None:
    """Undeclare/close Zenoh objects at exit without masking the real error."""
    for t in things:
        with contextlib.suppress(Exception):
            (t.undeclare if hasattr(t, "undeclare") else t.close)()
