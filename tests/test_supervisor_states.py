"""The supervisor state machine on synthetic health: each check latches fault; reset needs a request."""

from __future__ import annotations

import numpy as np
import pytest

from controller.service.supervisor import Health, State, Supervisor, SupervisorLimits


def healthy() -> Health:
    return Health(boards_seen=True, boards_operational=True, encoder_age_s=0.001, pressure_age_s=0.001,
                  q=np.zeros(3))


def running() -> Supervisor:
    sup = Supervisor(SupervisorLimits(0.02, np.ones(3), 0.05, overrun_fault_count=5))
    h = healthy()
    sup.step(h, 0.0)
    assert sup.state == State.WAITING_FOR_BOARDS
    sup.step(h, 0.002)
    assert sup.state == State.READY
    assert sup.request_start()[0]
    sup.step(h, 0.004)
    assert sup.state == State.RUNNING and sup.commanding
    return sup


def test_waits_for_boards() -> None:
    sup = Supervisor(SupervisorLimits(0.02, np.ones(3)))
    h = Health()
    for k in range(10):
        sup.step(h, k * 0.002)
    assert sup.state == State.WAITING_FOR_BOARDS
    ok, why = sup.request_start()
    assert not ok and "waiting_for_boards" in why


@pytest.mark.parametrize(("field", "value", "needle"), [
    ("encoder_age_s", 0.021, "encoder feedback stale"),
    ("pressure_age_s", 0.5, "pressure feedback stale"),
    ("heartbeat_lost", "valve_2", "heartbeat lost"),
    ("faulted_board", "encoder", "reports FAULT"),
    ("boards_operational", False, "left OPERATIONAL"),
    ("q", np.array([0.0, 1.06, 0.0]), "joint 2"),
    ("consecutive_overruns", 5, "overruns"),
])
def test_each_check_faults_in_the_same_cycle(field: str, value: object, needle: str) -> None:
    sup = running()
    h = healthy()
    setattr(h, field, value)
    sup.step(h, 0.006)
    assert sup.state == State.FAULT and needle in sup.reason
    assert not sup.commanding
    # latched: healthy again is not enough
    for k in range(5):
        sup.step(healthy(), 0.008 + k * 0.002)
    assert sup.state == State.FAULT
    assert not sup.request_start()[0]
    assert sup.request_reset(0.02)[0]
    assert sup.state == State.WAITING_FOR_BOARDS
    sup.step(healthy(), 0.022)
    assert sup.state == State.READY


def test_stop_and_reset() -> None:
    sup = running()
    sup.request_stop(0.01)
    sup.step(healthy(), 0.012)
    assert sup.state == State.SAFE_STOP and not sup.commanding
    assert sup.request_reset(0.014)[0]
    assert sup.state == State.READY
    ok, why = sup.request_reset(0.016)
    assert not ok and "nothing to reset" in why


def test_joint_limit_only_checked_when_running() -> None:
    sup = Supervisor(SupervisorLimits(0.02, np.ones(3)))
    h = healthy()
    h.q = np.array([1.2, 0.0, 0.0])
    sup.step(h, 0.0)
    sup.step(h, 0.002)
    assert sup.state == State.READY  # resting against a limit is no reason to refuse a move back


def test_a_note_never_overwrites_why_the_arm_faulted() -> None:
    sup = running()
    sup.note(0.005, "vision lost: protective stop")
    assert sup.reason == "vision lost: protective stop"  # running: the note is the reason
    h = healthy()
    h.encoder_age_s = 0.5
    sup.step(h, 0.006)
    assert sup.state == State.FAULT and "encoder feedback stale" in sup.reason
    sup.note(0.008, "vision back: resumed")
    assert "encoder feedback stale" in sup.reason  # latched
    assert sup.transitions[-1][2] == "vision back: resumed"  # still logged
