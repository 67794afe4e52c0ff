"""Passive stiffness, gravity equilibrium, damping and sign convention of the simulated arm
(docs/design.md#simulated-plant)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.config import Config
from sim.plant.arm import SoftArmPlant

DESIGN_STIFFNESS_AT_MAX = np.array([12.6, 5.6, 2.0])  # Nm/rad at P_t = 5 bar, q = 0
PT_MAX = 5.0


def measured_stiffness(plant: SoftArmPlant, joint: int, delta: float = 0.02) -> float:
    """Hold every joint in a stiff rig, displace ``joint`` by +-delta, read the rig's torque.

    At rest the rig torque balances muscles and gravity: tau_rig = G(q) - tau_muscle, so the restoring muscle
    torque is G(q) - tau_rig, with G from ArmModel.gravity_torque (gravity stays on).
    """
    restoring, angle = [], []
    for d in (-delta, delta):
        target = [0.0, 0.0, 0.0]
        target[joint] = d
        plant.set_state(target, [0.0, 0.0, 0.0])
        plant.hold_joints(target)
        plant.step(0.25)
        q = plant.q
        assert np.all(np.abs(plant.qd) < 1e-4), "rig not at rest"
        restoring.append((plant.arm.gravity_torque(q) - plant.hold_torque)[joint])
        angle.append(q[joint])
    return -(restoring[1] - restoring[0]) / (angle[1] - angle[0])


@pytest.mark.parametrize("pt", [5.0, 3.4, 1.5])
def test_passive_stiffness_at_zero_matches_design_and_scales_with_pt(pt: float) -> None:
    plant = SoftArmPlant(Config(), p0_bar=(pt / 2, pt / 2))
    k = np.array([measured_stiffness(plant, j) for j in range(3)])
    expected = DESIGN_STIFFNESS_AT_MAX * pt / PT_MAX
    np.testing.assert_allclose(k, expected, rtol=0.10)
    # and the physics agrees with the muscle model it was built from, much tighter than 10 %
    np.testing.assert_allclose(k, plant.muscles.stiffness_at_zero(pt), rtol=0.01)


def test_stiffness_is_proportional_to_total_pressure() -> None:
    ks = {}
    for pt in (5.0, 2.5):
        plant = SoftArmPlant(Config(), p0_bar=(pt / 2, pt / 2))
        ks[pt] = np.array([measured_stiffness(plant, j) for j in range(3)])
    np.testing.assert_allclose(ks[2.5] / ks[5.0], 0.5, rtol=0.02)


def test_gravity_loaded_equilibrium_matches_static_torque_balance() -> None:
    plant = SoftArmPlant(Config())
    p_ag = np.array([2.2, 2.8, 2.3])
    pressures = np.stack([p_ag, 5.0 - p_ag], axis=1)
    plant.set_pressures(pressures)
    plant.step(4.0)
    q = plant.q
    assert np.all(np.abs(plant.qd) < 1e-3), f"not at rest: qd = {plant.qd}"
    assert np.all(np.abs(q) > 0.02), f"equilibrium too trivial to test: q = {q}"
    tau = plant.muscles.torque(q, pressures[:, 0], pressures[:, 1])
    np.testing.assert_allclose(tau, plant.arm.gravity_torque(q), atol=2e-3)
    # the kinematics of the simulated bodies are the controller's kinematics
    np.testing.assert_allclose(plant.joint_positions(), plant.arm.joint_positions(q), atol=2e-4)


def test_sign_convention_matches_arm_model() -> None:
    cfg = Config()
    cfg0 = replace(cfg, robot=replace(cfg.robot, gravity_mps2=0.0))
    # more agonist pressure -> positive torque -> the joint turns counter-clockwise (q grows)
    plant = SoftArmPlant(cfg0, p0_bar=[(2.5, 2.5), (3.0, 2.0), (2.5, 2.5)])
    assert plant.muscle_torque[1] > 0
    plant.step(0.3)
    assert plant.q[1] > 0.05
    # a limp arm leaning counter-clockwise falls further that way; its tip goes to -x
    limp = SoftArmPlant(cfg, q0=[0.1, 0.0, 0.0], p0_bar=(0.0, 0.0))
    limp.step(0.2)
    assert limp.q[0] > 0.2
    assert limp.joint_positions()[1, 0] < -0.05  # the elbow has swung to -x
    assert np.all(np.abs(limp.q) <= np.asarray(cfg.robot.joint_limit_rad) + 0.01)


def test_joint_limits_hold() -> None:
    plant = SoftArmPlant(Config(), p0_bar=(0.0, 0.0), q0=[0.3, 0.3, 0.3])
    plant.step(1.5)
    assert np.all(plant.q <= 1.0 + 0.01)
    assert plant.q[0] > 0.95


@pytest.mark.parametrize("joint", [0, 2])
def test_damping_scales_with_total_pressure(joint: int) -> None:
    """Drive one joint through q = 0 at +-omega in the rig; half the torque difference is c * omega."""
    cfg = Config()
    cfg0 = replace(cfg, robot=replace(cfg.robot, gravity_mps2=0.0))
    omega, lead = 0.4, 0.08
    measured = {}
    for pt in (5.0, 3.4, 1.5):
        plant = SoftArmPlant(cfg0, p0_bar=(pt / 2, pt / 2))
        torque = []
        for sign in (1.0, -1.0):
            start = [0.0, 0.0, 0.0]
            start[joint] = -sign * omega * lead
            rates = [0.0, 0.0, 0.0]
            rates[joint] = sign * omega
            plant.set_state(start, rates)
            plant.hold_joints(start, rates)
            plant.step(lead)
            assert abs(plant.q[joint]) < 2e-3 and abs(plant.qd[joint] - sign * omega) < 1e-2
            # remove the (small) stiffness term at the q actually reached
            torque.append(plant.hold_torque[joint] + plant.muscle_torque[joint])
        measured[pt] = (torque[0] - torque[1]) / (2 * omega)
        expected = cfg.robot.damping_max_nms[joint] * pt / PT_MAX
        assert measured[pt] == pytest.approx(expected, rel=0.05)
    assert measured[5.0] > measured[3.4] > measured[1.5]
