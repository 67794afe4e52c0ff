"""Force plate and movable obstacle: static force = spring force and torque balance, finite impact peaks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.config import Config
from sim.plant.arm import SoftArmPlant
from sim.plant.contact import ForcePlateSpec, ObstacleSpec


def contact_joint_torque(plant: SoftArmPlant, link: int, point: tuple[float, float],
                         force_on_arm: np.ndarray) -> np.ndarray:
    """Joint torques of a force on ``link`` at ``point``: tau_j = (point - joint_j) x F for j <= link."""
    joints = plant.arm.joint_positions(plant.q)
    tau = np.zeros(3)
    for j in range(link + 1):
        r = np.asarray(point) - joints[j]
        tau[j] = r[0] * force_on_arm[1] - r[1] * force_on_arm[0]
    return tau


def lean_into_plate(plant: SoftArmPlant, extra_nm: float = -3.0) -> np.ndarray:
    """Constant pressures that would hold q = (-0.6, 0, 0) with an extra torque pushing towards the plate."""
    q = np.array([-0.6, 0.0, 0.0])
    tau = plant.arm.gravity_torque(q) + np.array([extra_nm, 0.0, 0.0])
    cmd = plant.muscles.command(q, tau, np.full(3, 5.0))
    pressures = np.stack([cmd.p_ag_bar, cmd.p_ant_bar], axis=1)
    for j in range(3):
        plant.set_valve_command(j, float(pressures[j, 0]), float(pressures[j, 1]))
    return pressures


def test_plate_at_rest_reads_k_times_penetration_and_balances_the_arm() -> None:
    plant = SoftArmPlant(Config(), force_plate=ForcePlateSpec(width_m=0.4, friction=0.0))
    pressures = lean_into_plate(plant)
    plant.step(4.0)
    plate = plant.plate
    assert plate is not None and plate.touch.touching
    assert np.all(np.abs(plant.qd) < 1e-3)
    f = plant.contact_force_n
    assert f > 1.0
    assert f == pytest.approx(plate.k * plate.displacement_m, rel=1e-3)
    assert 0.0 < plate.displacement_m < 1e-3
    # static balance of the arm: muscles - gravity + the plate's push (along its normal) = 0
    assert plate.touch.link is not None and plate.touch.point is not None
    push = np.array(plate.normal) * f
    tau_contact = contact_joint_torque(plant, plate.touch.link, plate.touch.point, push)
    tau_muscle = plant.muscles.torque(plant.q, pressures[:, 0], pressures[:, 1])
    np.testing.assert_allclose(tau_muscle - plant.arm.gravity_torque(plant.q) + tau_contact, 0.0, atol=0.02)
    assert np.abs(tau_contact).max() > 0.5


def impact(rate_hz: float, refine: int = 5) -> tuple[float, float, float]:
    cfg = Config()
    cfg = replace(cfg, plant=replace(cfg.plant, physics_rate_hz=rate_hz))
    plant = SoftArmPlant(cfg, force_plate=True, qd0=[-3.0, 0.0, 0.0], contact_refine=refine)
    lean_into_plate(plant)
    plant.step(0.6)
    hist = plant.contact_history
    assert hist is not None
    t_hit = hist.first_time_above(1.0)
    assert t_hit is not None
    return hist.peak(), hist.impulse(t_hit, 3.0), t_hit


def test_impact_peak_is_finite_and_does_not_depend_on_the_substep() -> None:
    peak, impulse, t_hit = impact(2000.0)
    fine_peak, fine_impulse, fine_hit = impact(8000.0)
    # an impulse/dt reading would grow ~4x here; the spring-mounted plate's peak converges
    assert peak == pytest.approx(fine_peak, rel=0.05)
    assert impulse == pytest.approx(fine_impulse, rel=0.05)
    assert t_hit == pytest.approx(fine_hit, abs=1e-3)
    # plausible: below the bound v * sqrt(k * m) + c * v with all the arm's and plate's mass behind ~1.5 m/s
    cfg = Config()
    m, v = sum(link.mass_kg for link in cfg.robot.links) + 0.2, 1.5
    bound = v * np.sqrt(cfg.plant.force_plate_k_npm * m) + cfg.plant.force_plate_c_nspm * v
    assert 20.0 < peak < bound


def test_force_history_integrates_impulse() -> None:
    plant = SoftArmPlant(Config(), force_plate=True)
    hist = plant.contact_history
    assert hist is not None
    for k in range(11):
        hist.append(0.1 * k, 10.0 if k in (3, 4, 5) else 0.0)
    assert hist.first_time_above(1.0) == pytest.approx(0.3)
    assert hist.peak() == 10.0
    assert hist.impulse(0.0, 3.0) == pytest.approx(3.0)  # trapezoid: 10 N over 0.2 s plus two 0.1 s ramps
    assert hist.impulse(0.35, 0.1) == pytest.approx(0.0)  # fewer than two samples in the window


HAND = ObstacleSpec(kind="circle", radius_m=0.04, position_m=(0.12, 0.62), friction=0.0)


def push_with_hand(spec: ObstacleSpec) -> tuple[SoftArmPlant, object]:
    plant = SoftArmPlant(Config())
    hand = plant.add_obstacle(spec)
    hand.set_velocity((-0.2, 0.0))
    plant.step(0.2)
    assert hand.force_n < 1e-3, "a hand moving in free space must read no force"
    plant.step(0.55)
    hand.set_velocity((0.0, 0.0))  # the mount stops at x = -0.03: 5 cm inside the link's resting outline
    plant.step(2.0)
    return plant, hand


def test_moving_hand_contact_force_balances_the_arm() -> None:
    plant, hand = push_with_hand(HAND)
    assert hand.touch.touching and hand.force_n > 0.2
    assert np.all(np.abs(plant.qd) < 1e-3)
    assert hand.touch.link == 2 and hand.touch.point is not None
    on_arm = -np.array(hand.force)  # the arm is pushed by what the hand presses into its mount
    tau_contact = contact_joint_torque(plant, hand.touch.link, hand.touch.point, on_arm)
    np.testing.assert_allclose(plant.muscle_torque - plant.arm.gravity_torque(plant.q) + tau_contact, 0.0,
                               atol=0.01)
    assert plant.joint_positions()[-1, 0] < -0.01  # the tip was pushed towards -x
    t, f = hand.history.arrays()
    assert t.size > 0 and f.max() < 50.0


def test_rigid_obstacle_reads_the_same_quasi_static_force() -> None:
    _, soft = push_with_hand(HAND)
    _, rigid = push_with_hand(replace(HAND, stiffness_npm=None))
    assert rigid.force_n == pytest.approx(soft.force_n, rel=0.05)


def test_obstacle_and_plate_survive_reset() -> None:
    plant = SoftArmPlant(Config(), force_plate=True)
    plate = plant.plate
    hand = plant.add_obstacle(HAND)
    hand.move_to((0.3, 0.3))
    plant.step(0.1)
    plant.reset()
    assert plant.obstacles == (hand,) and plant.plate is plate
    assert hand.position_m == pytest.approx(HAND.position_m)
    assert plant.plate is not None and plant.contact_force_n == 0.0
    with pytest.raises(ValueError, match="circle"):
        plant.add_obstacle(ObstacleSpec(kind="square"))  # type: ignore[arg-type]


def test_a_capsule_bar_stops_a_limp_arm() -> None:
    """A horizontal bar (rigid capsule) at shoulder height on the -x side catches a limp, falling arm."""
    plant = SoftArmPlant(Config(), q0=[0.05, 0.0, 0.0], p0_bar=(0.0, 0.0))
    bar = plant.add_obstacle(ObstacleSpec(kind="capsule", radius_m=0.015, half_length_m=0.1,
                                          position_m=(-0.35, 0.35), stiffness_npm=None))
    plant.step(2.0)
    assert bar.touch.touching and bar.force_n > 1.0
    assert plant.q[0] < 0.9  # held off its joint limit by the bar
    assert np.all(np.abs(plant.qd) < 0.05)


def test_resting_contact_stays_stable_at_the_lowest_physics_rate() -> None:
    """At 200 Hz a 0.2 kg plate on 1.5e5 N/m is unstable with one explicit force per substep; the plant
    splits resting-contact substeps as far as the spring needs."""
    cfg = Config()
    cfg = replace(cfg, plant=replace(cfg.plant, physics_rate_hz=200.0))
    plant = SoftArmPlant(cfg, force_plate=ForcePlateSpec(width_m=0.4))
    lean_into_plate(plant)
    plant.step(3.0)
    plate = plant.plate
    assert plate is not None and plate.touch.touching
    hist = plant.contact_history
    assert hist is not None and hist.peak() < 500.0
    assert plant.contact_force_n == pytest.approx(plate.k * plate.displacement_m, rel=1e-2)
    assert plant.contact_force_n > 1.0
