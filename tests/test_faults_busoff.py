"""Bus-off, which a udp_multicast bus cannot produce, against a fake bus state (lock-step; docs/faults.md).

Two ways a CAN controller reports bus-off: a socketcan error frame (class CAN_ERR_BUSOFF; python-can's
socketcan enables error frames by default) and, on interfaces that have one, ``bus.state`` turning
``BusState.ERROR`` (read by ``BoardLink`` every ``STATE_POLL_S``). Both must latch ``fault`` with the safe
pressures; error-warning/passive frames are counted and do not.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import can
import pytest

from controller.config import load_config
from controller.service.supervisor import State
from drivers.can.link import BoardLink
from sim.runners.lockstep import LockstepRunner

ERR_CRTL, ERR_BUSOFF, ERR_RESTARTED = 0x004, 0x040, 0x100


class ForcedStateBus(can.BusABC):
    """Delegates to ``inner``; ``state`` is whatever the test sets; ``inject`` queues received frames."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.forced = can.BusState.ACTIVE
        self.pending: list[can.Message] = []
        super().__init__(channel="forced-state")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.pending:
            return self.pending.pop(0), False
        return self.inner.recv(timeout), False

    @property
    def state(self) -> can.BusState:
        return self.forced

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self.forced = new_state

    def shutdown(self) -> None:
        super().shutdown()


def error_frame(cls: int, d1: int = 0) -> can.Message:
    return can.Message(arbitration_id=cls, data=bytes([0, d1, 0, 0, 0, 0, 0, 0]), is_error_frame=True,
                       is_extended_id=False)


@pytest.fixture
def rig() -> Iterator[tuple[LockstepRunner, ForcedStateBus]]:
    r = LockstepRunner(load_config(), record_s=5.0)
    bus = ForcedStateBus(r.ctl_bus)
    r.service.link.bus = bus
    r.start()
    r.move((0.2, -0.1, 0.1), hold_s=0.1)
    assert r.service.supervisor.state == State.RUNNING
    yield r, bus
    r.close()
    bus.shutdown()


def cycles_to_fault(r: LockstepRunner, limit: int) -> int:
    for k in range(1, limit + 1):
        r.step()
        if r.service.supervisor.state == State.FAULT:
            return k
    raise AssertionError(f"no fault in {limit} cycles: {r.service.supervisor.state} {r.service.supervisor.reason}")


def safe_everywhere(r: LockstepRunner) -> None:
    r.step()
    for j, v in enumerate(r.cfg.boards.valve):
        assert r.boards.setpoint(j) == pytest.approx(tuple(v.safe_pressure_bar), abs=1e-3)


def test_error_warning_frames_are_counted_not_a_fault(rig: Any) -> None:
    r, bus = rig
    bus.pending += [error_frame(ERR_CRTL, 0x0C), error_frame(ERR_CRTL, 0x30)]
    r.run(0.1)
    h = r.service.link.health
    assert r.service.link.counters["error_frame"] == 2 and h.error_warning and h.error_passive
    assert r.service.supervisor.state == State.RUNNING
    bus.pending.append(error_frame(ERR_CRTL, 0x40))  # back to error-active
    r.step()
    assert not h.error_warning and not h.error_passive


def test_bus_off_error_frame_faults_in_the_polling_cycle(rig: Any) -> None:
    r, bus = rig
    bus.pending.append(error_frame(ERR_BUSOFF))
    k = cycles_to_fault(r, 2)
    assert "bus-off" in r.service.supervisor.reason
    print(f"\nFAULT bus-off error frame (lock-step): {k} cycle(s)")
    safe_everywhere(r)
    bus.pending.append(error_frame(ERR_RESTARTED))
    r.step()
    r.service.submit(_reset())
    assert r.wait_state(State.READY, 1.0)


def test_bus_off_interface_state_faults(rig: Any) -> None:
    r, bus = rig
    bus.forced = can.BusState.ERROR
    bound = math.ceil(BoardLink.STATE_POLL_S / r.period) + 2
    k = cycles_to_fault(r, bound)
    assert "bus" in r.service.supervisor.reason and "ERROR" in r.service.supervisor.reason, r.service.supervisor.reason
    print(f"\nFAULT interface state ERROR (lock-step): {k} cycle(s), bound {bound}")
    safe_everywhere(r)
    # latched while the interface stays in ERROR: a reset does not get past waiting_for_boards
    r.service.submit(_reset())
    r.run(0.3)
    assert r.service.supervisor.state == State.WAITING_FOR_BOARDS
    bus.forced = can.BusState.ACTIVE
    assert r.wait_state(State.READY, 1.0)


def _reset() -> Any:
    from controller.service.commands import Command

    return Command("reset", {})
