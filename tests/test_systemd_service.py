"""The real service in real time talking to a stand-in systemd: READY after the boards answer, WATCHDOG
while the loop runs, STOPPING at the end — all sent by run_service's own SystemdHooks from its main thread
(a subprocess: the loop thread asks for real-time settings that should not leak into pytest)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import os, sys, threading, time
from dataclasses import replace
from controller.config import load_config, with_overrides
from controller.service.realtime import run_service
from sim.boards.realtime import run_realtime

cfg = load_config()
cfg = with_overrides(cfg, bus=replace(cfg.bus, interface="virtual", channel=f"notify-{os.getpid()}"),
                     loop=replace(cfg.loop, rt_priority=0, lock_memory=False),
                     perception=replace(cfg.perception, enabled=False))  # no camera in this rig
stop_plant = threading.Event()
plant = threading.Thread(target=run_realtime, args=(cfg,), kwargs={"stop": stop_plant}, daemon=True)
plant.start()
time.sleep(0.2)
status = run_service(cfg, duration=float(sys.argv[1]), telemetry=False)
stop_plant.set()
plant.join(3.0)
print("final", status["state"], status["loop"]["cycles"], status["loop"]["overruns"], flush=True)
"""


@pytest.mark.realtime
def test_ready_watchdog_stopping_from_the_running_service(tmp_path: Path) -> None:
    path = str(tmp_path / "notify.sock")
    mgr = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    mgr.bind(path)
    mgr.settimeout(20.0)
    env = {**os.environ, "NOTIFY_SOCKET": path, "WATCHDOG_USEC": "800000",
           "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, "3.0"], env=env, stdout=subprocess.PIPE, text=True)
    got: list[tuple[float, list[str]]] = []
    try:
        while True:
            fields = mgr.recv(4096).decode().split("\n")
            got.append((time.monotonic(), fields))
            if fields[0] == "STOPPING=1":
                break
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        mgr.close()
    assert proc.returncode == 0 and out.startswith("final"), out
    print(out)
    kinds = [f[0].split("=")[0] for _, f in got]
    ready = kinds.index("READY")
    assert kinds.count("READY") == 1
    # nothing but STATUS before READY, and READY names a state in which the boards have answered
    assert set(kinds[:ready]) <= {"STATUS"}
    ready_status = got[ready][1][1]
    assert ready_status.startswith("STATUS=ready") or ready_status.startswith("STATUS=running"), ready_status
    pets = [t for (t, f), k in zip(got, kinds, strict=True) if k == "WATCHDOG"]
    assert len(pets) >= 5  # ~2.5 s of running with a 0.8 s watchdog checked every 0.2 s
    assert max(b - a for a, b in zip(pets, pets[1:], strict=False)) < 0.8  # systemd would never have fired
    assert kinds[-1] == "STOPPING"
