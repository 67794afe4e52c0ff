"""Sensor faults the boards cannot see (valid frames, wrong values), in lock-step (docs/faults.md).

A noisy pressure sensor is harmless: measured pressures are telemetry, not part of the control law. A
stuck encoder's frames are valid (CRC, counter advancing), so the fieldbus checks pass; the motion check
(controller/safety/plausibility.py) sees a joint driven toward its reference that does not move at all and faults
before the joint reaches its mechanical stop.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from controller.config import load_config
from controller.service.supervisor import State
from sim.plant.sensors import SensorFault
from sim.runners.lockstep import LockstepRunner


@pytest.fixture
def runner() -> Iterator[LockstepRunner]:
    r = LockstepRunner(load_config(), record_s=10.0)
    r.start()
    r.move((0.0, 0.0, 0.0), hold_s=0.2)
    yield r
    r.close()


def test_noisy_pressure_sensor_is_not_a_fault(runner: LockstepRunner) -> None:
    r = runner
    for j in range(3):
        r.plant.set_pressure_fault(j, 0, SensorFault.noisy(0.1))
    res = r.move((0.3, -0.2, 0.2), hold_s=0.3)
    assert r.service.supervisor.state == State.RUNNING
    assert res.reached, res
    meas = r.recorder.series("p_meas_ag")[-100:]
    assert float(np.std(meas[:, 0])) > 0.03  # the noise is visible in telemetry


def test_stuck_encoder_is_detected(runner: LockstepRunner) -> None:
    r = runner
    r.plant.set_encoder_fault(0, SensorFault.stuck_at_last())
    t0 = r.t
    r.service.move_to((0.5, 0.0, 0.0))
    r.run(3.0)
    sup = r.service.supervisor
    print(f"\nFAULT stuck encoder j1 (lock-step): state {sup.state.value} ({sup.reason}), true q1 "
          f"{float(r.plant.q[0]):+.3f} rad, measured {float(r.service.estimator.q[0]):+.3f} rad")
    assert sup.state == State.FAULT
    assert "joint 1 did not move" in sup.reason and "stuck encoder" in sup.reason
    fault_t = [t for t, st, _ in sup.transitions if st == State.FAULT][0]
    assert fault_t - t0 < 0.5  # 0.36 s: the reference leads by 0.05 rad after ~0.16 s, then the 0.2 s window
    assert abs(float(r.plant.q[0])) < 0.5  # stopped well before the +1.0 rad stop (it was driven there before)
    assert np.allclose(r.service.p_cmd_ag, r.service.safe_ag) and np.allclose(r.service.p_cmd_ant, r.service.safe_ant)


def test_motion_check_does_not_fire_in_free_motion(runner: LockstepRunner) -> None:
    r = runner
    for target in ((0.6, -0.4, 0.3), (-0.5, 0.5, -0.6), (0.0, 0.0, 0.0)):
        res = r.move(target, hold_s=0.3)
        assert res.reached, res
        assert r.service.supervisor.state == State.RUNNING, r.service.supervisor.reason
