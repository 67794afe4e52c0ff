"""sd_notify over a real AF_UNIX datagram socket standing in for systemd, and the watchdog gate."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from controller.service.sdnotify import Notifier, watchdog_interval
from controller.service.watchdog import WatchdogGate


@pytest.fixture
def manager(tmp_path: Path) -> Iterator[tuple[str, socket.socket]]:
    """A filesystem datagram socket like the one systemd binds for a Type=notify unit."""
    path = str(tmp_path / "notify.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(2.0)
    yield path, s
    s.close()


def _recv(s: socket.socket) -> list[str]:
    return s.recv(4096).decode().split("\n")


def test_messages_reach_the_manager(manager: tuple[str, socket.socket]) -> None:
    path, s = manager
    n = Notifier(env={"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("boards answer,\nloop at 500 Hz")
    assert _recv(s) == ["READY=1", "STATUS=boards answer, loop at 500 Hz"]  # the newline cannot split fields
    assert n.watchdog()
    assert _recv(s) == ["WATCHDOG=1"]
    assert n.status("running")
    assert _recv(s) == ["STATUS=running"]
    assert n.extend_timeout(2.5)
    assert _recv(s) == ["EXTEND_TIMEOUT_USEC=2500000"]
    assert n.stopping("valves to safe pressures")
    assert _recv(s) == ["STOPPING=1", "STATUS=valves to safe pressures"]
    assert n.sent == 5 and n.failed == 0
    n.close()


def test_abstract_socket_address() -> None:
    name = f"softarm-test-{os.getpid()}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    s.settimeout(2.0)
    try:
        n = Notifier(env={"NOTIFY_SOCKET": "@" + name})
        assert n.watchdog()
        assert _recv(s) == ["WATCHDOG=1"]
    finally:
        s.close()


def test_no_op_outside_systemd_and_no_exception_without_listener(tmp_path: Path) -> None:
    n = Notifier(env={})
    assert not n.enabled
    assert not n.ready() and not n.watchdog() and not n.stopping()
    assert n.sent == 0 and n.failed == 0
    gone = Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "nobody-listens.sock")})
    assert gone.enabled
    assert not gone.watchdog()  # ENOENT/ECONNREFUSED is counted, never raised
    assert gone.failed == 1
    assert not Notifier(env={"NOTIFY_SOCKET": "vsock:2:1234"}).enabled


def test_a_child_process_notifies_like_a_service(manager: tuple[str, socket.socket]) -> None:
    path, s = manager
    code = ("from controller.service.sdnotify import Notifier, watchdog_interval\n"
            "n = Notifier()\n"
            "n.ready('up'); n.notify(f'X_INTERVAL={watchdog_interval()}')\n")
    env = {**os.environ, "NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"}
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=60)
    assert _recv(s) == ["READY=1", "STATUS=up"]
    assert _recv(s) == ["X_INTERVAL=2.0"]


def test_watchdog_interval_from_environment() -> None:
    assert watchdog_interval({}) is None
    assert watchdog_interval({"WATCHDOG_USEC": "1500000"}) == 1.5
    assert watchdog_interval({"WATCHDOG_USEC": "0"}) is None
    assert watchdog_interval({"WATCHDOG_USEC": "junk"}) is None
    assert watchdog_interval({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid())}) == 1.0
    assert watchdog_interval({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid() + 1)}) is None


def test_gate_pets_only_a_healthy_loop_that_keeps_its_deadlines() -> None:
    # 10 Hz: a 0.5 s window holds 5 cycles, half of them (2) may overrun
    g = WatchdogGate(interval_s=2.0, max_cycle_age_s=0.1, rate_hz=10.0, max_overrun_fraction=0.5)
    assert g.check_period_s == 0.5
    assert not g.check(0.0, None, 0, True) and "not run" in g.reason
    assert g.check(0.5, 0.499, 0, True) and g.reason == ""
    assert not g.check(0.6, 0.599, 0, True)          # not due yet: paces itself
    assert g.check(1.0, 0.998, 2, True)              # 2 overruns in the window: tolerated
    assert not g.check(1.5, 1.498, 6, True) and "overruns" in g.reason
    assert g.check(2.0, 1.998, 6, True)              # one bad window, then petted again
    assert not g.check(2.5, 2.2, 6, True) and "stalled" in g.reason
    assert not g.check(3.0, 2.999, 6, False) and "supervisor" in g.reason
    assert g.pets == 3 and g.withheld == 4


def test_a_stuck_loop_stops_the_pets_for_longer_than_watchdogsec() -> None:
    g = WatchdogGate(interval_s=1.0)
    t, last_pet = 0.0, 0.0
    gaps = []
    for i in range(400):  # 10 ms steps: running, then stuck from 1.0 s on
        t = i * 0.01
        last_cycle = t if t < 1.0 else 0.999
        if g.check(t, last_cycle, 0, True):
            gaps.append(t - last_pet)
            last_pet = t
    assert max(gaps) <= 0.5  # while running: well inside WatchdogSec
    assert last_pet <= 1.0 + g.max_cycle_age_s and t - last_pet > g.interval_s  # stuck: systemd fires


def test_hooks_ready_once_boards_answer_then_status_and_watchdog(manager: tuple[str, socket.socket]) -> None:
    from controller.service.systemd_hooks import SystemdHooks

    path, s = manager
    s.settimeout(0.3)
    hooks = SystemdHooks(Notifier(env={"NOTIFY_SOCKET": path}), WatchdogGate(interval_s=0.4))
    hooks.tick(0.0, "waiting_for_boards", "", 10, 0.0, 0)
    assert _recv(s) == ["STATUS=waiting_for_boards; 10 cycles, 0 overruns"]  # no READY while boards are silent
    hooks.tick(0.05, "waiting_for_boards", "", 35, 0.049, 0)
    with pytest.raises(TimeoutError):
        s.recv(4096)
    hooks.tick(0.1, "ready", "boards operational", 60, 0.099, 0)
    assert _recv(s) == ["READY=1", "STATUS=ready (boards operational); 60 cycles, 0 overruns"]
    assert _recv(s) == ["WATCHDOG=1"]
    hooks.tick(0.15, "ready", "boards operational", 85, 0.149, 0)   # same state, gate not due: silence
    hooks.tick(0.2, "running", "move", 110, 0.199, 0)
    assert _recv(s) == ["STATUS=running (move); 110 cycles, 0 overruns"]
    assert _recv(s) == ["WATCHDOG=1"]
    hooks.tick(0.3, "running", "move", 160, 0.1, 0)                  # loop stalled: no pet
    with pytest.raises(TimeoutError):
        s.recv(4096)
    hooks.stopping()
    assert _recv(s) == ["STOPPING=1", "STATUS=stopping: valves to safe pressures"]
