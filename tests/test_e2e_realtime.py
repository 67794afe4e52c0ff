"""End to end in real time across processes: plant, controller and a Zenoh client, each its own process.

The simulated boards + plant (``softarm sim plant``) and the controller service (``softarm controller``)
talk CAN over ``udp_multicast`` inside a network namespace this test creates and deletes
(docs/design.md#buses-on-one-host);
a third process (tests/e2e_client.py) receives telemetry over Zenoh (tcp/127.0.0.1 inside the namespace)
and sends a ``move`` that the arm then executes. Needs root; skipped with the reason otherwise, except
under CI=true, where it fails.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.zenoh_session import free_tcp_port
from sim.procs.netns import fifo_prefix, in_netns, multicast_netns, netns_problem, stop_processes

ROOT = Path(__file__).resolve().parents[1]
TARGET = [0.4, -0.3, 0.25]


def _need_netns() -> None:
    problem = netns_problem()
    if problem:
        if os.environ.get("CI") == "true":
            pytest.fail(problem + " — and CI=true, so this is a failure, not a skip")
        pytest.skip("end-to-end test " + problem)


@pytest.mark.realtime
@pytest.mark.netns
def test_plant_controller_and_zenoh_client_in_three_processes(tmp_path: Path) -> None:
    _need_netns()
    port = free_tcp_port()
    conf = tmp_path / "e2e.yaml"
    conf.write_text("bus:\n  interface: udp_multicast\n  channel: 239.74.163.41\n"
                    f"zenoh:\n  listen: [tcp/127.0.0.1:{port}]\n  connect: []\n"
                    "  allow_unauthenticated: true\n"  # the development switch (sim bus): plumbing under test
                    "perception:\n  enabled: false\n"  # no camera in this rig (on by default)
                    f"flight_recorder:\n  dir: {tmp_path / 'flight'}\n")
    status_file = tmp_path / "status.json"
    py = sys.executable
    procs: list[subprocess.Popen[str]] = []
    with multicast_netns("softarm-e2e") as ns:
        try:
            # the boards stand in for hardware: a starved plant process would trip its own watchdog
            plant_cmd = [*fifo_prefix(70), py, "-m", "softarm", "sim", "plant", "--config", str(conf),
                         "--duration", "40"]
            plant = subprocess.Popen(in_netns(ns, plant_cmd),
                                     cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            procs.append(plant)
            ctl = subprocess.Popen(in_netns(ns, [py, "-m", "softarm", "controller", "--config", str(conf),
                                                 "--duration", "35", "--status-json", str(status_file)]),
                                   cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            procs.append(ctl)
            client = subprocess.run(in_netns(ns, [py, str(ROOT / "tests" / "e2e_client.py"), "--connect",
                                                  f"tcp/127.0.0.1:{port}", "--target", json.dumps(TARGET),
                                                  "--timeout", "25"]),
                                    cwd=ROOT, capture_output=True, text=True, timeout=60)
            ctl.send_signal(signal.SIGTERM)  # ip netns exec execs the command: this is the controller
            c_out, c_err = ctl.communicate(timeout=20)
        finally:
            stop_processes(procs)
    assert client.returncode == 0, client.stderr
    seen = json.loads(client.stdout.strip().splitlines()[-1])
    assert ctl.returncode == 0, c_err[-3000:]
    status = json.loads(status_file.read_text())
    assert seen["received"] > 20, seen
    assert seen["bad_reply"]["ok"] is False and "joint limit" in seen["bad_reply"]["reason"]
    assert seen["reply"]["ok"] is True, (seen["reply"], seen["states"], status["transitions"])
    assert seen["reached"], (seen, status["state"], status["reason"])
    assert status["q_target"] == pytest.approx(TARGET)
    assert max(abs(a - b) for a, b in zip(status["q"], TARGET, strict=True)) < 0.02, status
    assert status["loop"]["cycles"] > 200
