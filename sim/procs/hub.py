"""Starting ``softarm sim canhub`` as its own process and learning the address it bound (port 0: any free)."""

from __future__ import annotations

import contextlib
import subprocess
import time
from pathlib import Path

HUB_RT_PRIORITY = 75  # above the simulated boards' 70: the medium must not wait for the physics
LISTENING = "canhub: listening on "


def hub_args(listen: str = "127.0.0.1:0") -> list[str]:
    """The interpreter arguments (after ``sys.executable``) of a hub that prints no periodic counters."""
    return ["-m", "softarm", "sim", "canhub", "--listen", listen, "--stats", "0"]


def await_hub_address(proc: subprocess.Popen[bytes], stdout: Path, timeout: float = 20.0) -> str:
    """The ``HOST:PORT`` the hub process bound; it prints it once its socket is open."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        with contextlib.suppress(OSError):
            for line in stdout.read_text(encoding="utf-8", errors="replace").splitlines():
                if line.startswith(LISTENING):
                    return line[len(LISTENING):].split()[0]
        if proc.poll() is not None:
            raise RuntimeError(f"the CAN hub exited with code {proc.returncode} before listening (see {stdout})")
        time.sleep(0.05)
    raise RuntimeError(f"the CAN hub did not report its address within {timeout:g} s (see {stdout})")
