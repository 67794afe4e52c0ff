import numpy as np
import pytest

from controller.config import Config
from controller.control.actuator import MuscleModel
from controller.control.arm_model import ArmModel


@pytest.fixture()
def models() -> tuple[ArmModel, MuscleModel]:
    c = Config()
    return ArmModel.from_config(c.robot), MuscleModel.from_config(c.muscles, c.pressure)


def test_stiffness_at_zero_matches_design_table(models: tuple[ArmModel, MuscleModel]) -> None:
    _, m = models
    np.testing.assert_allclose(m.stiffness_at_zero(5.0), [12.6, 5.6, 2.0], rtol=0.02)
    np.testing.assert_allclose(m.stiffness_at_zero(2.5), m.stiffness_at_zero(5.0) / 2)


def test_gravity_is_gradient_of_potential(models: tuple[ArmModel, MuscleModel]) -> None:
    arm, _ = models
    q = np.array([0.4, -0.7, 0.3])

    def potential(x: np.ndarray) -> float:
        return float(np.dot(arm.masses, arm.link_centres(x)[:, 1])) * arm.gravity

    h = 1e-6
    num = [(potential(q + h * e) - potential(q - h * e)) / (2 * h) for e in np.eye(3)]
    np.testing.assert_allclose(arm.gravity_torque(q), num, atol=1e-6)
    np.testing.assert_allclose(arm.gravity_torque(np.zeros(3)), 0.0, atol=1e-12)


def test_tip_jacobian_matches_finite_difference(models: tuple[ArmModel, MuscleModel]) -> None:
    arm, _ = models
    q = np.array([0.2, 0.5, -0.9])
    h = 1e-7
    num = np.stack([(arm.joint_positions(q + h * e)[-1] - arm.joint_positions(q)[-1]) / h
                    for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(arm.tip_jacobian(q), num, atol=1e-5)


def test_inverse_map_reproduces_torque_and_total_pressure(models: tuple[ArmModel, MuscleModel]) -> None:
    _, m = models
    q = np.array([0.5, -0.3, 0.2])
    tau = np.array([2.0, -1.0, 0.3])
    cmd = m.command(q, tau, np.full(3, 3.4))
    np.testing.assert_allclose(cmd.p_ag_bar + cmd.p_ant_bar, 3.4)
    np.testing.assert_allclose(m.torque(q, cmd.p_ag_bar, cmd.p_ant_bar), tau, atol=1e-9)
    assert not cmd.saturated.any()


def test_stiffness_wins_when_torque_cannot_be_met(models: tuple[ArmModel, MuscleModel]) -> None:
    _, m = models
    cmd = m.command(np.zeros(3), np.array([50.0, 0.0, 0.0]), np.full(3, 1.5))
    assert cmd.p_ag_bar[0] + cmd.p_ant_bar[0] == pytest.approx(1.5)
    assert cmd.p_ant_bar[0] == pytest.approx(0.0)
    assert cmd.saturated[0] and cmd.torque_nm[0] < 50.0
    assert (cmd.p_ag_bar <= m.p_max_bar).all() and (cmd.p_ant_bar >= 0).all()
