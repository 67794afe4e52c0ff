"""Sensor faults the boards cannot see (valid frames, wrong values), in lock-step (docs/faults.md).

A noisy pressure sensor is harmless: measured pressures are telemetry, not part of the control law. A
stuck encoder is a known gap: its frames are valid (CRC, counter advancing), so nothing in the supervisor
notices, and the controller pushes the joint toward a target it never sees it reach — to the mechanical
stop. The strict xfail documents that and turns into a failure the day a plausibility check lands.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from controller.config import load_config
from controller.supervisor import State
from sim.lockstep import LockstepRunner
from sim.plant.sensors import SensorFault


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


@pytest.mark.xfail(strict=True, reason="known gap: a stuck encoder (valid frames, frozen value) is not detected; "
                                       "the joint is driven to its mechanical stop (docs/faults.md)")
def test_stuck_encoder_is_detected(runner: LockstepRunner) -> None:
    r = runner
    r.plant.set_encoder_fault(0, SensorFault.stuck_at_last())
    r.service.move_to((0.5, 0.0, 0.0))
    r.run(3.0)
    print(f"\nFAULT stuck encoder j1 (lock-step): state {r.service.supervisor.state.value}, true q1 "
          f"{float(r.plant.q[0]):+.3f} rad, measured {float(r.service.estimator.q[0]):+.3f} rad")
    assert r.service.supervisor.state == State.FAULT
