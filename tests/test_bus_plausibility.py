"""Plausibility on the bus (controller/safety/bus_plausibility.py): frames that pass every fieldbus check
(CRC, counter, length, timeouts) but carry values physics cannot produce fault the arm with a reason in the
cycle they arrive — an encoder step faster than the joint can move, a pressure outside the sensor's range,
a board's sensor-fault bit — and ordinary motion never does."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

import pytest

from controller.config import load_config
from controller.safety.bus_plausibility import BusPlausibility
from controller.service.supervisor import State
from drivers.can import protocol as p
from sim.runners.lockstep import LockstepRunner


class Enc(NamedTuple):
    q: tuple[float, float, float]
    rx_time: float
    status: int


class Pr(NamedTuple):
    p_ag_bar: float
    p_ant_bar: float
    rx_time: float
    status: int


def check() -> BusPlausibility:
    return BusPlausibility([6.0, 8.0, 10.0], 0.002, (-0.5, 6.0), p.STATUS_SENSOR_FAULT)


def test_encoder_step_bound_scales_with_the_time_between_frames() -> None:
    c = check()
    assert c.encoder(Enc((0.0, 0.0, 0.0), 0.000, 0)) == ""
    assert c.encoder(Enc((0.011, 0.0, 0.0), 0.002, 0)) == ""  # 5.5 rad/s: possible
    assert "joint 1 encoder jumped" in c.encoder(Enc((0.030, 0.0, 0.0), 0.004, 0))  # 9.5 rad/s on joint 1
    c = check()
    c.encoder(Enc((0.0, 0.0, 0.0), 0.0, 0))
    assert c.encoder(Enc((0.0, 0.0, 0.5), 0.100, 0)) == ""  # 0.5 rad over 100 ms without frames: 5 rad/s
    assert "joint 3" in c.encoder(Enc((0.0, 0.0, 1.5), 0.102, 0))
    assert c.faults["encoder_step"] == 1
    assert c.encoder(Enc((0.0, 0.0, 1.5), 0.102, 0)) == ""  # the same reading again is not re-judged


def test_pressure_range_and_fault_bits() -> None:
    c = check()
    assert c.pressure(0, Pr(2.0, -0.03, 0.0, 0)) == ""
    assert "outside the sensor range" in c.pressure(0, Pr(6.5, 1.0, 0.002, 0))
    assert "antagonist" in c.pressure(1, Pr(1.0, -3.0, 0.002, 0))
    assert "sensor fault" in c.pressure(2, Pr(1.0, 1.0, 0.002, p.STATUS_SENSOR_FAULT))
    assert c.pressure(2, Pr(1.0, 1.0, 0.002, p.STATUS_SAFE_PRESSURE | p.STATUS_CMD_ERROR)) == ""  # not new
    assert c.pressure(2, Pr(1.0, 1.0, 0.004, p.STATUS_SAFE_PRESSURE | p.STATUS_CMD_ERROR)) == ""  # other bits
    assert "encoder board reports a sensor fault" in c.encoder(Enc((0.0, 0.0, 0.0), 0.0, p.STATUS_SENSOR_FAULT))
    assert dict(c.faults) == {"pressure_range": 2, "sensor_fault_bit": 2}


@pytest.fixture
def runner() -> Iterator[LockstepRunner]:
    r = LockstepRunner(load_config(), record_s=5.0)
    r.start()
    r.move((0.2, -0.1, 0.1), hold_s=0.2)
    assert r.service.supervisor.state == State.RUNNING
    yield r
    r.close()


class _Once:
    """Stands in for a simulated board's feedback codec: the next frame it encodes is changed by ``change``
    (status, values) -> (status, values); the frame is otherwise the board's own (its SYNC echo, its CRC)."""

    def __init__(self, codec: Any, change: Callable[[int, tuple[float, ...]], tuple[int, tuple[float, ...]]]) -> None:
        self.codec, self.change, self.done = codec, change, False
        self.can_id = codec.can_id

    def encode(self, echo: int, status: int, *values: float) -> bytearray:
        if not self.done:
            self.done = True
            status, values = self.change(status, values)
        return self.codec.encode(echo, status, *values)


def _inject(r: LockstepRunner, board: Any,
            change: Callable[[int, tuple[float, ...]], tuple[int, tuple[float, ...]]]) -> int:
    """The next feedback frame of ``board`` carries a changed value; cycles until the supervisor faults."""
    board.fb = _Once(board.fb, change)
    for k in range(1, 5):
        r.step()
        if r.service.supervisor.state == State.FAULT:
            return k
    raise AssertionError(f"no fault: {r.service.supervisor.state} {r.service.supervisor.reason}")


def _valve(r: LockstepRunner, joint: int) -> Any:
    return next(v for v in r.boards.valves if v.spec.joint == joint)


def test_a_one_radian_encoder_step_inside_the_limits_faults_at_once(runner: LockstepRunner) -> None:
    r = runner
    k = _inject(r, r.boards.encoder, lambda st, q: (st, (q[0], q[1] + 1.0, q[2])))
    assert k <= 2  # the cycle that polls the frame
    assert "joint 2 encoder jumped +1.0" in r.service.supervisor.reason
    assert r.service.status()["plausibility"]["faults"] == {"encoder_step": 1}


@pytest.mark.parametrize(("ag", "ant", "status", "needle"), [
    (6.5, 1.0, 0, "outside the sensor range"),
    (1.0, -3.0, 0, "outside the sensor range"),
    (1.5, 1.5, p.STATUS_SENSOR_FAULT, "sensor fault"),
])
def test_implausible_pressure_frames_fault(runner: LockstepRunner, ag: float, ant: float, status: int,
                                           needle: str) -> None:
    r = runner
    k = _inject(r, _valve(r, 1), lambda st, _v: (st | status, (ag, ant)))
    assert k <= 2
    assert needle in r.service.supervisor.reason and "joint 2" in r.service.supervisor.reason


def test_encoder_sensor_fault_bit_faults(runner: LockstepRunner) -> None:
    r = runner
    _inject(r, r.boards.encoder, lambda st, q: (st | p.STATUS_SENSOR_FAULT, q))
    assert "encoder board reports a sensor fault" in r.service.supervisor.reason


def test_fast_free_motion_is_plausible() -> None:
    """The fastest free motion the controller can ask for (Table I's step reference, trajectory limits at
    20 rad/s, 200 rad/s^2) at the softest stiffness stays under the physical limits: no fault."""
    from sim.experiments.arm_common import step_config

    cfg = step_config(load_config())
    r = LockstepRunner(cfg, record_s=6.0)
    try:
        r.start()
        for target in ((0.9, -0.9, 0.9), (-0.9, 0.9, -0.9), (0.0, 0.0, 0.0)):
            r.move(target, hold_s=0.5)
            assert r.service.supervisor.state == State.RUNNING, r.service.supervisor.reason
        peak = r.service.bus_check.peak_speed_radps
        assert max(peak) > 0.5  # it did move fast
        assert all(v < lim for v, lim in zip(peak, cfg.robot.max_joint_speed_radps, strict=True)), peak
    finally:
        r.close()
