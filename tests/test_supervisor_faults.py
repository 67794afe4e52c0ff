"""Injected faults in lock-step: safe pressures within the documented cycles, reset brings it back."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from controller.config import load_config
from controller.service.commands import Command
from controller.service.supervisor import State
from sim.runners.lockstep import LockstepRunner


@pytest.fixture
def runner() -> Iterator[LockstepRunner]:
    r = LockstepRunner(load_config(), record_s=10.0)
    r.start()
    r.move((0.3, -0.2, 0.1), hold_s=0.3)
    assert r.service.supervisor.state == State.RUNNING
    yield r
    r.close()


def bound_cycles(r: LockstepRunner, timeout_s: float) -> int:
    """docs/supervisor.md: a timeout T is detected at most ceil(T / period) + 2 cycles after the last frame."""
    return math.ceil(timeout_s / r.period) + 2


def safe_pressures(r: LockstepRunner) -> list[tuple[float, float]]:
    return [tuple(v.safe_pressure_bar) for v in r.cfg.boards.valve]  # type: ignore[misc]


def run_to_fault(r: LockstepRunner, max_cycles: int) -> int:
    for k in range(1, max_cycles + 1):
        r.step()
        if r.service.supervisor.state == State.FAULT:
            return k
    raise AssertionError(f"no fault within {max_cycles} cycles: {r.service.supervisor.state}")


def test_encoder_silent_safe_stop_then_reset(runner: LockstepRunner) -> None:
    r = runner
    enc = r.cfg.boards.encoder_node_id
    r.boards.faults(enc).silent = True
    bound = bound_cycles(r, r.cfg.boards.feedback_timeout_ms / 1000.0)
    k = run_to_fault(r, bound)
    assert k <= bound
    assert "encoder feedback stale" in r.service.supervisor.reason
    # the safe pressures are commanded in the fault cycle itself and reach the valves at once
    r.step()
    for j, safe in enumerate(safe_pressures(r)):
        assert r.boards.setpoint(j) == pytest.approx(safe, abs=1e-3)
    # latched: the encoder comes back, the fault stays
    r.boards.faults(enc).silent = False
    r.run(0.2)
    assert r.service.supervisor.state == State.FAULT
    r.service.move_to((0.0, 0.0, 0.0))
    r.step()
    assert r.service.supervisor.state == State.FAULT  # a move does not clear a fault
    r.service.submit(Command("reset"))
    assert r.wait_state(State.READY, 1.0)
    res = r.move((0.2, 0.2, 0.2), hold_s=1.5)
    assert r.service.supervisor.state == State.RUNNING and res.final_error_rad < 0.02


def test_valve_board_silent_is_stale_pressure(runner: LockstepRunner) -> None:
    r = runner
    r.boards.faults(r.cfg.boards.valve[1].node_id).silent = True
    k = run_to_fault(r, bound_cycles(r, r.cfg.boards.feedback_timeout_ms / 1000.0))
    assert "pressure feedback stale" in r.service.supervisor.reason, k


def test_bad_crc_frames_are_not_used(runner: LockstepRunner) -> None:
    r = runner
    r.boards.faults(r.cfg.boards.encoder_node_id).bad_crc = True
    run_to_fault(r, bound_cycles(r, r.cfg.boards.feedback_timeout_ms / 1000.0))
    assert r.service.link.counters["crc"] > 0
    assert "encoder" in r.service.supervisor.reason


def test_frozen_counter_is_stale(runner: LockstepRunner) -> None:
    r = runner
    r.boards.faults(r.cfg.boards.encoder_node_id).frozen_counter = True
    run_to_fault(r, bound_cycles(r, r.cfg.boards.feedback_timeout_ms / 1000.0))
    assert r.service.link.counters["counter_repeat"] > 0


def test_stop_command_and_reset(runner: LockstepRunner) -> None:
    r = runner
    r.service.submit(Command("stop"))
    r.step()
    assert r.service.supervisor.state == State.SAFE_STOP
    r.step()
    for j, safe in enumerate(safe_pressures(r)):
        assert r.boards.setpoint(j) == pytest.approx(safe, abs=1e-3)
    r.service.submit(Command("reset"))
    r.step()
    assert r.service.supervisor.state == State.READY


def test_joint_limit_violation_faults(runner: LockstepRunner) -> None:
    r = runner
    r.plant.set_state(np.array([0.3, 1.2, 0.1]))  # shove joint 2 past its limit
    k = run_to_fault(r, 3)
    assert "joint 2" in r.service.supervisor.reason and k <= 2


def test_overruns_fault(runner: LockstepRunner) -> None:
    r = runner
    st = r.service.stats
    st.consecutive_overruns = r.cfg.loop.overrun_fault_count  # as the loop driver would count them
    r.step()
    assert r.service.supervisor.state == State.FAULT and "overruns" in r.service.supervisor.reason
