"""Across two processes: the simulated boards in one, a BoardLink controller in the other, on
``udp_multicast`` inside a network namespace this test creates and deletes (docs/design.md#buses-on-one-host), and on
``udp_hub`` through a :class:`~drivers.can.udp_hub.CanHub` on 127.0.0.1 (no root needed).

The netns variant needs root for ``ip netns``; skipped with the reason otherwise, except under CI=true,
where it fails. Run as a script (``--role boards|controller [--hub HOST:PORT]``) it is one of the processes.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
GROUP = "239.74.163.9"
PORT = 43119
Q = (0.125, -0.25, 0.5)


def _need_root() -> None:
    problem = None
    if os.geteuid() != 0:
        problem = "udp_multicast test needs root to create a network namespace (ip netns add)"
    elif shutil.which("ip") is None:
        problem = "udp_multicast test needs the 'ip' tool (iproute2) to create a network namespace"
    if problem:
        if os.environ.get("CI") == "true":
            pytest.fail(problem + " — and CI=true, so this is a failure, not a skip")
        pytest.skip(problem)


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@pytest.mark.realtime
@pytest.mark.netns
def test_boards_and_controller_in_two_processes_over_udp_multicast() -> None:
    _need_root()
    ns = f"softarm-can-{uuid.uuid4().hex[:8]}"
    _ip("netns", "add", ns)
    procs: list[subprocess.Popen[str]] = []
    try:
        _ip("-n", ns, "link", "set", "lo", "up")
        _ip("-n", ns, "link", "set", "lo", "multicast", "on")
        _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "lo")
        script = str(Path(__file__).resolve())

        def start(role: str, seconds: float) -> subprocess.Popen[str]:
            return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, script, "--role", role,
                                     "--seconds", str(seconds)], cwd=ROOT, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)

        procs.append(start("boards", 8.0))
        time.sleep(0.5)
        procs.append(start("controller", 3.0))
        outs = [p.communicate(timeout=60) for p in procs]
        for p, (_, err) in zip(procs, outs, strict=True):
            assert p.returncode == 0, err
        boards = json.loads(outs[0][0].strip().splitlines()[-1])
        ctrl = json.loads(outs[1][0].strip().splitlines()[-1])
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(5)
        subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
    assert ns not in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout

    _check_exchange(boards, ctrl)
    assert ctrl["echoes_dropped"] > 500  # the controller's own SYNC/commands came back and were dropped


def _check_exchange(boards: dict[str, Any], ctrl: dict[str, Any]) -> None:
    assert ctrl["operational"], ctrl
    assert ctrl["q"] == pytest.approx(list(Q), abs=1e-4)
    assert [x for pr in ctrl["pressures"] for x in pr] == pytest.approx([2.0, 1.0, 2.5, 0.5, 1.0, 2.0], abs=2e-4)
    c = ctrl["counters"]
    assert c["rx_ok"] > 500 and c["crc"] == 0 and c["wrong_length"] == 0
    assert c["unexpected_id"] == 0  # a node never hears its own frames
    assert boards["cmd_ok"] > 500 and boards["crc"] == 0 and boards["sync"] > 200
    assert boards["watchdog_trips"] == 3  # the controller left first: each valve board went safe


@pytest.mark.realtime
def test_boards_and_controller_in_two_processes_over_udp_hub() -> None:
    from drivers.can.udp_hub import CanHub

    script = str(Path(__file__).resolve())
    procs: list[subprocess.Popen[str]] = []
    with CanHub("127.0.0.1:0") as hub:
        def start(role: str, seconds: float) -> subprocess.Popen[str]:
            return subprocess.Popen([sys.executable, script, "--role", role, "--seconds", str(seconds),
                                     "--hub", hub.channel], cwd=ROOT, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
        try:
            procs.append(start("boards", 8.0))
            time.sleep(0.5)
            procs.append(start("controller", 3.0))
            outs = [p.communicate(timeout=60) for p in procs]
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait(5)
        stats = hub.stats()
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
    boards = json.loads(outs[0][0].strip().splitlines()[-1])
    ctrl = json.loads(outs[1][0].strip().splitlines()[-1])
    _check_exchange(boards, ctrl)
    assert ctrl["echoes_dropped"] is None  # nothing to filter: the hub never sends a node its own frames
    assert stats["nodes_joined"] == 2 and stats["nodes_left"] == 2 and stats["bad_datagrams"] == 0
    assert stats["frames_forwarded"] >= ctrl["counters"]["rx_ok"] + boards["cmd_ok"]


def _bus_cfg(hub: str | None) -> dict[str, Any]:
    return {"interface": "udp_hub", "channel": hub} if hub else {"interface": "udp_multicast", "channel": GROUP}


def _role_boards(seconds: float, hub: str | None) -> None:
    from controller.config import config_from_dict
    from sim.boards.fake_plant import FakePlant
    from sim.boards.realtime import run_realtime

    def plant(_: object) -> FakePlant:
        fp = FakePlant()
        fp.q = list(Q)
        return fp

    cfg = config_from_dict({"bus": _bus_cfg(hub)})
    s = run_realtime(cfg, duration=seconds, plant_factory=plant, bus_kwargs={} if hub else {"port": PORT})
    print(json.dumps(s.board_counters))


def _role_controller(seconds: float, hub: str | None) -> None:
    from board_driver import drive_boards

    from controller.config import config_from_dict
    from controller.service.boards_layout import layout_from_config
    from drivers.can import BoardLink, EchoFilterBus, open_bus

    cfg = config_from_dict({"bus": _bus_cfg(hub)})
    bus = open_bus(cfg.bus.interface, cfg.bus.channel, cfg.bus.bitrate, **({} if hub else {"port": PORT}))
    link = BoardLink(bus, layout_from_config(cfg))
    operational = drive_boards(link, seconds, 1.0 / 250.0)
    assert isinstance(bus, EchoFilterBus) != bool(hub)
    print(json.dumps({
        "operational": operational and link.all_operational(),
        "q": list(link.encoder.q) if link.encoder else None,
        "pressures": [[pr.p_ag_bar, pr.p_ant_bar] if pr else None for pr in link.pressure],
        "counters": link.counters,
        "echoes_dropped": bus.echoes_dropped if isinstance(bus, EchoFilterBus) else None,
    }))
    bus.shutdown()


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--role", choices=["boards", "controller"], required=True)
    ap.add_argument("--seconds", type=float, required=True)
    ap.add_argument("--hub", default=None, help="udp_hub HOST:PORT (default: udp_multicast in the netns)")
    a = ap.parse_args()
    (_role_boards if a.role == "boards" else _role_controller)(a.seconds, a.hub)
