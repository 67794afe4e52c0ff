"""Simulated time, substepping, determinism, state setting and reset of the plant."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.config import Config
from sim.plant.arm import SoftArmPlant
from sim.plant.interface import PlantIO


def drive(plant: PlantIO, duration: float, dt: float) -> list[tuple[float, ...]]:
    """A little open-loop 'controller': sinusoidal setpoints, reading every sensor every period."""
    out = []
    for k in range(round(duration / dt)):
        t = k * dt
        for j in range(3):
            plant.set_valve_command(j, 2.5 + 0.8 * np.sin(3 * t + j), 2.5 - 0.8 * np.sin(3 * t + j))
        plant.step(dt)
        out.append(plant.read_encoders() + plant.read_pressures(0) + plant.read_pressures(2))
    return out


def test_simulated_time_is_exact_when_dt_is_not_a_multiple_of_the_substep() -> None:
    plant = SoftArmPlant(Config())
    for _ in range(600):
        plant.step(1.0 / 600.0)
    assert plant.time == pytest.approx(1.0, abs=1e-12)
    assert plant.physics_time == pytest.approx(1.0, abs=1e-12)
    for _ in range(1000):
        plant.step(0.00037)
    assert plant.time == pytest.approx(1.37, abs=1e-12)
    assert 0.0 <= plant.time - plant.physics_time < plant.substep_s
    with pytest.raises(ValueError):
        plant.step(-0.001)


def test_lock_step_is_deterministic_and_independent_of_how_time_is_chopped() -> None:
    cfg = Config()
    a, b = SoftArmPlant(cfg, seed=3), SoftArmPlant(cfg, seed=3)
    assert drive(a, 1.0, 0.002) == drive(b, 1.0, 0.002)
    np.testing.assert_array_equal(a.q, b.q)
    # the same commands at the same times, stepped in 1 ms or in one 2 ms step: same physics
    c, d = SoftArmPlant(cfg), SoftArmPlant(cfg)
    for k in range(250):
        for p in (c, d):
            p.set_valve_command(0, 3.0 if k % 50 < 25 else 2.0, 2.0)
        c.step(0.002)
        d.step(0.001)
        d.step(0.001)
    np.testing.assert_array_equal(c.q, d.q)
    assert abs(c.q[0]) > 0.01


def kinetic_energy(plant: SoftArmPlant) -> float:
    return sum(0.5 * b.mass * b.velocity.dot(b.velocity) + 0.5 * b.moment * b.angular_velocity ** 2
               for b in plant.bodies)


def test_set_state_places_the_bodies_consistently() -> None:
    cfg = Config()
    cfg0 = replace(cfg, robot=replace(cfg.robot, gravity_mps2=0.0))
    plant = SoftArmPlant(cfg0, p0_bar=(0.0, 0.0))  # no muscle force, no damping, no gravity: a free chain
    q, qd = np.array([0.4, -0.7, 0.3]), np.array([0.5, -0.2, 1.0])
    plant.set_state(q, qd)
    np.testing.assert_allclose(plant.q, q, atol=1e-12)
    np.testing.assert_allclose(plant.qd, qd, atol=1e-12)
    np.testing.assert_allclose(plant.joint_positions(), plant.arm.joint_positions(q), atol=1e-12)
    e0 = kinetic_energy(plant)
    plant.step(0.1)
    # velocities consistent with the joints: the solver had nothing to remove, energy is conserved
    assert kinetic_energy(plant) == pytest.approx(e0, rel=0.01)
    np.testing.assert_allclose(plant.joint_positions(), plant.arm.joint_positions(plant.q), atol=1e-4)
    assert np.all(np.abs(plant.q) < 1.0)


def test_reset_returns_to_the_initial_conditions() -> None:
    cfg = Config()
    plant = SoftArmPlant(cfg, q0=[0.1, 0.0, -0.1], seed=5)
    first = drive(plant, 0.2, 0.002)
    plant.set_external_torque([1.0, 0.0, 0.0])
    plant.step(0.3)
    plant.reset()
    assert plant.time == 0.0
    np.testing.assert_allclose(plant.q, [0.1, 0.0, -0.1])
    assert drive(plant, 0.2, 0.002) == first


def test_external_torque_is_applied_in_joint_space() -> None:
    cfg = Config()
    plant = SoftArmPlant(cfg)
    plant.hold_joints([0.0, 0.0, 0.0])
    plant.set_external_torque([0.3, -0.2, 0.1])
    plant.step(0.3)
    # at rest the rig balances the external torque (gravity and muscles are ~0 at q ~ 0)
    np.testing.assert_allclose(plant.hold_torque, [-0.3, 0.2, -0.1], atol=2e-3)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError):
        SoftArmPlant(Config(), q0=[0.0, 0.0])
    with pytest.raises(ValueError):
        SoftArmPlant(Config(), contact_refine=0)
    with pytest.raises(ValueError, match="joint limits"):
        SoftArmPlant(Config(), q0=[0.0, 1.5, 0.0])


def test_sensors_read_the_state_at_plant_time_between_substeps() -> None:
    """A SYNC in real time arrives between physics substeps; the encoders and pressure sensors read the arm as
    of ``time`` (as a real board latches on the SYNC), not as of the last substep — the sample instant must not
    wander by up to a substep (the contact observer reads that as an external torque)."""
    cfg = replace(Config(), plant=replace(Config().plant, physics_rate_hz=1000.0, pressure_noise_bar=0.0,
                                          encoder_counts_per_rev=1 << 30))
    a, c = SoftArmPlant(cfg, qd0=(1.0, -0.8, 0.6)), SoftArmPlant(cfg, qd0=(1.0, -0.8, 0.6))
    for p in (a, c):
        p.set_valve_command(0, 4.0, 1.0)
    a.step(0.0127)  # past the valves' dead time: the pressures are moving
    c.step(0.012)
    q4, p4 = c.q, c.pressures[0]
    c.step(0.001)
    q5, p5 = c.q, c.pressures[0]
    assert a.physics_time == pytest.approx(0.012) and a.time == pytest.approx(0.0127)
    assert abs(p5[0] - p4[0]) > 0.01
    q_read = np.array(a.read_encoders())
    # the 0.7 ms past the last substep is in the reading (~0.5 mrad at ~0.7 rad/s) ...
    assert np.abs(q_read - a.q).max() > 3e-4
    # ... and it lies where the physics gets to 0.7 of the way into the next substep
    np.testing.assert_allclose(q_read, q4 + 0.7 * (q5 - q4), atol=1e-5)
    assert np.all(np.abs(np.array(a.read_pressures(0)) - (p4 + 0.7 * (p5 - p4))) < 0.1 * np.abs(p5 - p4) + 1e-6)
    # whole substeps (lock-step): exactly the state, nothing extrapolated
    b = SoftArmPlant(cfg, qd0=(1.0, -0.8, 0.6))
    b.step(0.012)
    np.testing.assert_array_equal(np.array(b.read_encoders()), np.array([b._encoders[j].read(b.q[j]) for j in
                                                                         range(3)]))
