"""Run files: how ``softarm monitor`` / ``record`` / ``foxglove`` find a controller or demo on this host.

A process that listens on Zenoh endpoints (``softarm demo``, ``softarm controller`` with ``zenoh.listen``)
writes ``<run dir>/<robot>.<role>.json`` with its endpoints and pid, and removes it when it stops. A client
started without ``--connect`` or ``--config`` reads every run file of its robot whose pid is still alive and
connects to their endpoints; a file whose process is gone is reported as stale and ignored. Nothing is sent
anywhere: the files only name ``tcp/127.0.0.1`` endpoints the processes listen on anyway.

The run dir is ``$SOFTARM_RUN_DIR``, else ``$XDG_RUNTIME_DIR/softarm``, else ``/tmp/softarm-<uid>``
(docs/telemetry.md, "Attaching to a running system").
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

FORMAT = "softarm-run"
VERSION = 1


def run_dir() -> Path:
    """Where run files live (not created here)."""
    env = os.environ.get("SOFTARM_RUN_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg:
        return Path(xdg) / "softarm"
    return Path(tempfile.gettempdir()) / f"softarm-{os.getuid()}"


def run_file(robot: str, role: str, directory: Path | None = None) -> Path:
    return (directory or run_dir()) / f"{robot}.{role}.json"


def announce(robot: str, role: str, endpoints: list[str], *, directory: Path | None = None,
             pid: int | None = None, **extra: Any) -> Path:
    """Write (atomically) the run file of ``role`` for ``robot``; returns its path. Raises OSError."""
    d = directory or run_dir()
    d.mkdir(parents=True, exist_ok=True, mode=0o700)
    path = run_file(robot, role, d)
    pid = os.getpid() if pid is None else pid
    doc = {"format": FORMAT, "version": VERSION, "robot": robot, "role": role, "endpoints": list(endpoints),
           "pid": pid, "pid_start": _start_ticks(pid), "host": socket.gethostname(), "netns": net_namespace(),
           "started_unix": round(time.time(), 3), **extra}
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def withdraw(path: Path, pid: int | None = None) -> None:
    """Remove a run file if it is still the one ``pid`` (default: this process) wrote."""
    with contextlib.suppress(OSError, ValueError):
        doc = json.loads(path.read_text(encoding="utf-8"))
        if int(doc.get("pid", -1)) == (os.getpid() if pid is None else pid):
            path.unlink()


def _start_ticks(pid: int) -> str | None:
    """The process's start time (clock ticks since boot, /proc/PID/stat field 22); None where unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[-1].split()[19]  # fields after "(comm)": state is field 3, starttime 22


def net_namespace() -> str | None:
    """This process's network namespace ("net:[inode]"): loopback endpoints only mean something inside it."""
    try:
        return os.readlink("/proc/self/ns/net")
    except OSError:
        return None


def pid_alive(pid: int, start: str | None = None) -> bool:
    """Whether ``pid`` runs and, when ``start`` is known, is the same process (not a reused pid)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # exists, owned by someone else
    now = _start_ticks(pid)
    return start is None or now is None or now == start


@dataclass
class Discovery:
    """What the run dir says about ``robot``: live announcements, and the files skipped (with why)."""

    directory: Path
    live: list[dict[str, Any]] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)

    @property
    def chosen(self) -> list[dict[str, Any]]:
        """The system to attach to: the newest live demo (its file names all its endpoints), else the newest
        controller. Several systems of one robot name on one host are unrelated: never merged."""
        for role in ("demo", "controller"):
            docs = sorted((d for d in self.live if d.get("role") == role),
                          key=lambda d: -float(d.get("started_unix", 0.0)))
            if docs:
                return docs[:1]
        return sorted(self.live, key=lambda d: -float(d.get("started_unix", 0.0)))[:1]

    @property
    def endpoints(self) -> list[str]:
        """The chosen system's endpoints, without duplicates."""
        seen: dict[str, None] = {}
        for doc in self.chosen:
            for ep in doc.get("endpoints", []):
                seen.setdefault(str(ep), None)
        return list(seen)

    def describe(self) -> str:
        """One line for a person: which process announced what (and how many others are running)."""
        if not self.live:
            return f"nothing running announced itself in {self.directory}"
        parts = [f"softarm {d.get('role')} (pid {d.get('pid')}) in {d.get('_path')}" for d in self.chosen]
        others = len(self.live) - len(self.chosen)
        return "announced by " + "; ".join(parts) + (
            f"; {others} other announcement(s) here too (the newest demo wins; --connect chooses)" if others else "")


def discover(robot: str, directory: Path | None = None) -> Discovery:
    """The live run files of ``robot`` (malformed, foreign or stale ones are listed in ``skipped``)."""
    d = directory or run_dir()
    found = Discovery(d)
    with contextlib.suppress(OSError):
        for path in sorted(d.glob(f"{robot}.*.json")):
            try:
                doc = json.loads(path.read_text(encoding="utf-8"))
                if not isinstance(doc, dict) or doc.get("format") != FORMAT or doc.get("robot") != robot:
                    raise ValueError("not a softarm run file")
                eps = doc.get("endpoints")
                if not isinstance(eps, list) or not all(isinstance(e, str) and "/" in e for e in eps):
                    raise ValueError("no valid endpoint list")
                pid = int(doc.get("pid", -1))
            except (OSError, ValueError, TypeError) as exc:
                found.skipped.append(f"{path}: {exc}")
                continue
            start = doc.get("pid_start")
            if doc.get("host") not in (None, socket.gethostname()) or not pid_alive(
                    pid, start if isinstance(start, str) else None):
                found.skipped.append(f"{path}: stale (pid {pid} is not running)")
                continue
            if doc.get("netns") not in (None, net_namespace()):
                found.skipped.append(f"{path}: in another network namespace ({doc.get('netns')})")
                continue
            doc["_path"] = str(path)
            found.live.append(doc)
    return found
