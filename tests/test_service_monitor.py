"""``softarm monitor`` against an in-process lock-step service over loopback Zenoh."""

from __future__ import annotations

import json
import threading
import time

import pytest

from controller.config import load_config
from controller.service.remote import RemoteInterface
from drivers.zenoh_session import free_tcp_port, open_session
from sim.runners.lockstep import LockstepRunner
from softarm.cli import main
from softarm.commands.monitor import render


def test_monitor_json_prints_telemetry(capsys: pytest.CaptureFixture[str]) -> None:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    session = open_session(listen=[ep], connect=[])
    r = LockstepRunner(load_config(), record_s=20.0)
    remote = RemoteInterface(r.service, session, loop_period_s=0.2)
    stop = threading.Event()

    def drive() -> None:
        while not stop.is_set():
            r.run(0.01)
            time.sleep(0.005)

    th = threading.Thread(target=drive, daemon=True)
    th.start()
    try:
        assert main(["monitor", "--json", "--count", "8", "--connect", ep, "--timeout", "15"]) == 0
    finally:
        stop.set()
        th.join(5)
        remote.close()
        session.close()
        r.close()
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    assert len(lines) == 8
    states = [d for d in lines if d["key"].endswith("telemetry/state")]
    assert states and all(d["v"] == 1 and len(d["q"]) == 3 for d in states)
    view = render(states[-1], None, None, {"state": 1, "loop": 0, "reply": 0})
    assert "q (rad)" in view and states[-1]["state"].upper() in view


def test_monitor_gives_up_without_a_controller() -> None:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    assert main(["monitor", "--json", "--connect", ep, "--timeout", "0.5"]) == 1
