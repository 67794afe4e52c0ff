"""The service's Zenoh face in-process (lock-step service, loopback Zenoh on a free port)."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

from controller.config import load_config
from controller.service.remote import RemoteInterface
from controller.service.supervisor import State
from controller.service.telemetry import decode, keys
from drivers.zenoh_session import free_tcp_port, open_session
from sim.runners.lockstep import LockstepRunner


class Rig:
    def __init__(self) -> None:
        ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.cfg = load_config()
        self.k = keys(self.cfg.zenoh.robot)
        self.svc_s = open_session(listen=[ep], connect=[])
        self.cli_s = open_session(connect=[ep])
        self.runner = LockstepRunner(self.cfg, record_s=10.0)
        self.remote = RemoteInterface(self.runner.service, self.svc_s, loop_period_s=0.2)
        self.states: list[dict[str, Any]] = []
        self.loops: list[dict[str, Any]] = []
        self.replies: list[dict[str, Any]] = []
        self.subs = [
            self.cli_s.declare_subscriber(self.k["state"], lambda s: self.states.append(decode(s.payload.to_bytes()))),
            self.cli_s.declare_subscriber(self.k["loop"], lambda s: self.loops.append(decode(s.payload.to_bytes()))),
            self.cli_s.declare_subscriber(self.k["reply"],
                                          lambda s: self.replies.append(json.loads(s.payload.to_bytes()))),
        ]
        time.sleep(0.3)

    def step_while(self, th: threading.Thread) -> None:
        while th.is_alive():
            self.runner.run(0.01)
            time.sleep(0.001)

    def ask(self, op: str, payload: str) -> dict[str, Any]:
        box: dict[str, Any] = {}

        def q() -> None:
            for reply in self.cli_s.get(f"{self.k['cmd']}/{op}", payload=payload.encode(), timeout=3.0):
                if reply.ok is not None:
                    box.update(json.loads(reply.ok.payload.to_bytes()))

        th = threading.Thread(target=q)
        th.start()
        self.step_while(th)
        return box

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.remote.close()
        self.cli_s.close()
        self.svc_s.close()
        self.runner.close()


@pytest.fixture(scope="module")
def rig() -> Iterator[Rig]:
    r = Rig()
    r.runner.start()
    yield r
    r.close()


@pytest.mark.parametrize(("op", "payload", "needle"), [
    ("move", '{"q": [0, 0, 2.5]}', "outside the joint limit"),
    ("move", '{"q": [0, NaN, 0]}', "finite"),
    ("move", '{"q": [0, 0]}', "list of 3"),
    ("move", '{"target": [0, 0, 0]}', "unknown field"),
    ("teleport", "{}", "unknown command"),
    ("stiffness", '{"policy": "squishy"}', "policy must be one of"),
    ("reset", "{}", "nothing to reset"),
])
def test_bad_commands_refused_with_reason(rig: Rig, op: str, payload: str, needle: str) -> None:
    rep = rig.ask(op, payload)
    assert rep["ok"] is False and needle in rep["reason"], rep


def test_move_over_zenoh_is_executed_and_telemetry_flows(rig: Rig) -> None:
    rep = rig.ask("move", '{"q": [0.3, 0.2, -0.2], "id": 42}')
    assert rep["ok"] is True and rep["id"] == 42, rep
    rig.runner.run(1.8)
    assert rig.runner.service.supervisor.state == State.RUNNING
    q = rig.runner.service.estimator.q
    assert max(abs(q[0] - 0.3), abs(q[1] - 0.2), abs(q[2] + 0.2)) < 0.02
    time.sleep(0.3)
    assert len(rig.states) > 50
    last = rig.states[-1]
    assert last["state"] == "running" and last["seq"] > rig.states[0]["seq"]
    for field in ("q", "q_ref", "tau_c", "tau", "f_r", "p_cmd_ag", "p_meas_ant", "pt", "stiffness_pct"):
        assert len(last[field]) == 3
    assert rig.loops and "lateness_us" in rig.loops[-1]


def test_put_command_answers_on_reply_key(rig: Rig) -> None:
    n = len(rig.replies)
    rig.cli_s.put(f"{rig.k['cmd']}/move", b'{"q": [5, 0, 0], "id": "p1"}')
    rig.cli_s.put(f"{rig.k['cmd']}/stiffness", b'{"policy": "constant", "pct": 80, "id": "p2"}')
    t_end = time.monotonic() + 3.0
    while time.monotonic() < t_end and len(rig.replies) < n + 2:
        rig.runner.run(0.02)
        time.sleep(0.005)
    got = {r["id"]: r for r in rig.replies[n:]}
    assert got["p1"]["ok"] is False and "joint limit" in got["p1"]["reason"]
    assert got["p2"]["ok"] is True
    assert rig.runner.service.stiffness.name == "constant"


def test_status_and_liveliness(rig: Rig) -> None:
    box: dict[str, Any] = {}

    def q() -> None:
        for reply in rig.cli_s.get(rig.k["status"], timeout=3.0):
            if reply.ok is not None:
                box.update(json.loads(reply.ok.payload.to_bytes()))

    th = threading.Thread(target=q)
    th.start()
    th.join(5.0)
    assert box["state"] in ("running", "ready") and set(box["boards"]) == {"valve_j1", "valve_j2", "valve_j3",
                                                                          "encoder"}
    tokens = [str(r.ok.key_expr) for r in rig.cli_s.liveliness().get(rig.k["alive"], timeout=2.0) if r.ok]
    assert tokens == [rig.k["alive"]]


def test_commands_are_handled_on_the_gateway_thread_never_on_a_zenoh_thread(rig: Rig) -> None:
    """No Python runs on Zenoh's own threads (an ordinary thread preempted while holding the GIL would stall
    the loop): the validator and the submit run on the service's gateway thread."""
    svc = rig.runner.service
    seen: list[str] = []
    orig = svc.submit

    def spy(cmd: Any, slot: Any = None) -> None:
        seen.append(threading.current_thread().name)
        orig(cmd, slot)

    svc.submit = spy  # type: ignore[method-assign]
    try:
        rig.cli_s.put(f"{rig.k['cmd']}/stop", b"{}")
        rep = rig.ask("stiffness", '{"policy": "max"}')
    finally:
        del svc.submit
    assert rep.get("ok") is True, rep
    assert seen and set(seen) == {"softarm-gateway"}, seen


def test_a_query_the_loop_never_applies_is_answered_with_a_time_out(rig: Rig) -> None:
    """A get whose command the loop does not take within QUERY_WAIT_S gets a refusal, and the gateway stays
    free meanwhile: a status query asked while it waits is answered at once."""
    from controller.service import remote as remote_mod

    box: dict[str, Any] = {}

    svc = rig.runner.service
    assert rig.ask("stiffness", '{"policy": "max"}').get("ok") is True
    before = svc.stiffness.name

    def q() -> None:  # nobody steps the loop: the command stays queued
        for reply in rig.cli_s.get(f"{rig.k['cmd']}/stiffness", payload=b'{"policy": "v_vst"}', timeout=5.0):
            if reply.ok is not None:
                box.update(json.loads(reply.ok.payload.to_bytes()))

    t0 = time.monotonic()
    th = threading.Thread(target=q)
    th.start()
    time.sleep(0.1)
    t_status = time.monotonic()
    status = [json.loads(r.ok.payload.to_bytes()) for r in rig.cli_s.get(rig.k["status"], timeout=3.0)
              if r.ok is not None]
    status_s = time.monotonic() - t_status
    th.join(timeout=10.0)
    waited = time.monotonic() - t0
    assert status and "state" in status[0]
    assert status_s < remote_mod.QUERY_WAIT_S  # not queued behind the pending command
    assert box.get("ok") is False and "in time" in box.get("reason", ""), box
    assert waited >= remote_mod.QUERY_WAIT_S * 0.9
    rig.runner.run(0.05)  # the loop runs again: a command answered "not applied" stays not applied
    assert svc.stiffness.name == before != "v_vst"
