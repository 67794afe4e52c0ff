"""Valve dead time / lag / saturation, encoder quantisation, seeded sensor noise and sensor fault hooks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.config import Config
from sim.plant.arm import SoftArmPlant
from sim.plant.sensors import SensorFault


def pressure_trace(plant: SoftArmPlant, duration: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    t, p = [], []
    for _ in range(round(duration / dt)):
        plant.step(dt)
        t.append(plant.time)
        p.append(plant.pressures[0, 0])
    return np.array(t), np.array(p)


@pytest.mark.parametrize("t_cmd", [0.1, 0.10037])  # on a substep boundary, and between two substeps
def test_pressure_step_has_dead_time_then_first_order_lag(t_cmd: float) -> None:
    cfg = Config()
    lag, dead = cfg.plant.valve_lag_s, cfg.plant.valve_dead_time_s
    plant = SoftArmPlant(cfg, p0_bar=(1.0, 1.0))
    plant.step(t_cmd)
    plant.set_valve_command(0, 3.0, 1.0)
    t0 = plant.physics_time
    t, p = pressure_trace(plant, 0.3, 0.0005)
    t = t + (plant.physics_time - plant.time)  # sample times on the physics clock
    assert np.all(p[t <= t_cmd + dead - 1e-9] == 1.0), "pressure moved before the dead time"
    assert t0 <= t_cmd
    at_tau = np.interp(t_cmd + dead + lag, t, p)
    assert (at_tau - 1.0) / 2.0 == pytest.approx(1.0 - math.exp(-1.0), abs=0.01)
    assert p[-1] == pytest.approx(3.0, abs=0.01)
    # the antagonist (commanded unchanged) and the other joints did not move
    np.testing.assert_allclose(plant.pressures[1:], 1.0)
    assert plant.pressures[0, 1] == 1.0


def test_setpoints_saturate_to_supply_range() -> None:
    cfg = Config()
    plant = SoftArmPlant(cfg)
    plant.set_valve_command(1, 9.0, -2.0)
    plant.step(1.0)
    np.testing.assert_allclose(plant.setpoints[1], [cfg.pressure.p_max_bar, 0.0])
    np.testing.assert_allclose(plant.pressures[1], [cfg.pressure.p_max_bar, 0.0], atol=1e-6)


def test_encoders_are_quantised() -> None:
    plant = SoftArmPlant(Config())
    q = np.array([0.123456789, -0.4, 0.77777])
    plant.set_state(q)
    res = plant.encoder_resolution_rad
    assert res == pytest.approx(2 * math.pi / 65536)
    enc = np.array(plant.read_encoders())
    assert np.all(np.abs(enc - q) <= res / 2 + 1e-12)
    np.testing.assert_allclose(enc / res, np.round(enc / res), atol=1e-9)
    assert plant.read_encoders() == tuple(enc)  # no noise on a healthy encoder


def read_many(plant: SoftArmPlant, n: int, joint: int = 0) -> np.ndarray:
    return np.array([plant.read_pressures(joint) for _ in range(n)])


def test_pressure_noise_is_gaussian_and_deterministic_for_a_seed() -> None:
    cfg = Config()
    a = read_many(SoftArmPlant(cfg, seed=7), 4000)
    b = read_many(SoftArmPlant(cfg, seed=7), 4000)
    c = read_many(SoftArmPlant(cfg, seed=8), 4000)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.mean(axis=0) == pytest.approx([2.5, 2.5], abs=0.001)
    assert a.std(axis=0) == pytest.approx([cfg.plant.pressure_noise_bar] * 2, rel=0.1)
    # each channel has its own stream: reading another joint in between does not change this one's noise
    p = SoftArmPlant(cfg, seed=7)
    inter = []
    for _ in range(100):
        p.read_pressures(2)
        inter.append(p.read_pressures(0))
    np.testing.assert_array_equal(np.array(inter), a[:100])


def test_stuck_sensors_hold_their_last_value() -> None:
    plant = SoftArmPlant(Config())
    plant.set_state([0.1, 0.2, 0.3])
    before = plant.read_encoders()
    p_before = plant.read_pressures(1)
    plant.set_encoder_fault(1, SensorFault.stuck_at_last())
    plant.set_pressure_fault(1, 0, SensorFault.stuck_at_last())
    plant.set_state([0.5, -0.5, 0.0])
    plant.set_valve_command(1, 4.0, 1.0)
    plant.step(0.5)
    enc = plant.read_encoders()
    assert enc[1] == before[1]
    assert enc[0] != before[0]  # only the faulty channel is stuck
    p = plant.read_pressures(1)
    assert p[0] == p_before[0]
    assert p[1] == pytest.approx(1.0, abs=0.05)
    plant.clear_faults()
    assert plant.read_encoders()[1] == pytest.approx(plant.q[1], abs=plant.encoder_resolution_rad)
    assert plant.read_pressures(1)[0] == pytest.approx(4.0, abs=0.05)


def test_noisy_sensors_add_the_injected_noise() -> None:
    cfg = Config()
    plant = SoftArmPlant(cfg)
    plant.set_encoder_fault(2, SensorFault.noisy(0.01))
    plant.set_pressure_fault(0, 1, SensorFault.noisy(0.2))
    enc = np.array([plant.read_encoders() for _ in range(3000)])
    assert enc[:, 2].std() == pytest.approx(0.01, rel=0.1)
    assert np.all(enc[:, :2] == 0.0)
    pr = read_many(plant, 3000)
    assert pr[:, 1].std() == pytest.approx(math.hypot(0.2, cfg.plant.pressure_noise_bar), rel=0.1)
    assert pr[:, 0].std() == pytest.approx(cfg.plant.pressure_noise_bar, rel=0.15)
    with pytest.raises(ValueError):
        SensorFault.noisy(-1.0)
