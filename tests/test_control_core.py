"""Reference generator, estimator and the Arimoto law, without hardware."""

from __future__ import annotations

import numpy as np
import pytest

from controller.config import load_config
from controller.control.arimoto import ArimotoController
from controller.control.arm_model import ArmModel
from controller.control.estimator import JointEstimator
from controller.control.trajectory import PointToPoint


def test_point_to_point_respects_limits_and_arrives_together() -> None:
    vmax, amax = np.array([1.0, 1.2, 1.5]), np.array([4.0, 5.0, 6.0])
    tr = PointToPoint(vmax, amax)
    dur = tr.move_to(np.array([0.8, -0.5, 0.3]), t=1.0)
    ts = np.arange(1.0, 1.0 + dur + 0.2, 0.001)
    qs = np.array([tr.update(t).copy() for t in ts])
    v = np.diff(qs, axis=0) / 0.001
    a = np.diff(v, axis=0) / 0.001
    assert np.all(np.abs(v) <= vmax * 1.001)
    assert np.all(np.abs(a) <= amax * 1.01 + 1e-6)
    assert np.allclose(qs[-1], [0.8, -0.5, 0.3])
    assert np.allclose(qs[0], 0.0)
    # all joints on one straight line in joint space: ratios constant
    mid = qs[len(qs) // 2]
    assert mid[1] / mid[0] == pytest.approx(-0.5 / 0.8)
    assert tr.done(1.0 + dur)


def test_retarget_keeps_position_continuous() -> None:
    tr = PointToPoint((1.0, 1.0, 1.0), (4.0, 4.0, 4.0))
    tr.move_to(np.array([0.5, 0.5, 0.5]), 0.0)
    before = tr.update(0.3).copy()
    tr.move_to(np.array([-0.5, 0.0, 0.0]), 0.3)
    assert np.allclose(tr.update(0.3), before)


def test_short_move_is_triangular() -> None:
    tr = PointToPoint((1.0,), (4.0,))
    dur = tr.move_to(np.array([0.01]), 0.0)
    assert dur == pytest.approx(2.0 * np.sqrt(0.01 / 4.0))
    assert tr.update(dur)[0] == pytest.approx(0.01)


def test_at_predicts_the_reference_without_moving_it() -> None:
    """PointToPoint.at: the reference update() will give at those times (planned, time-scaled, triangular,
    standing), and the reference itself does not move."""
    for target, rate in (((0.8, -0.3, 0.1), 1.0), ((0.8, -0.3, 0.1), 0.4), ((0.05, 0.0, 0.0), 1.0),
                         ((0.0, 0.0, 0.0), 1.0)):
        tr = PointToPoint((1.0, 1.5, 2.0), (4.0, 6.0, 8.0))
        tr.move_to(target, 0.2)
        if rate != 1.0:
            tr.set_rate(rate, 0.5)
        ts = np.linspace(0.6, 3.0, 241)
        before = tr.q_ref.copy()
        pred = tr.at(ts)
        assert np.array_equal(tr.q_ref, before) and pred.shape == (241, 3) and tr.at(1.0).shape == (3,)
        assert np.allclose(pred, [tr.update(t).copy() for t in ts], atol=1e-12)


def test_joint_positions_many_is_joint_positions_per_configuration() -> None:
    from controller.config import load_config
    from controller.control.arm_model import ArmModel

    arm = ArmModel.from_config(load_config().robot)
    qs = np.random.default_rng(3).uniform(-1.0, 1.0, (7, 3))
    many = arm.joint_positions_many(qs)
    assert many.shape == (7, 4, 2)
    assert np.allclose(many, [arm.joint_positions(q) for q in qs], atol=1e-12)


def test_estimator_velocity_and_repeated_samples() -> None:
    est = JointEstimator(3, cutoff_hz=40.0)
    w = np.array([0.5, -0.3, 1.0])
    for k in range(200):
        t = k * 0.002
        est.update(w * t, t)
    assert np.allclose(est.qd, w, atol=1e-3)
    assert not est.update(w * 0.398, 0.398)  # same stamp: not a new sample
    assert np.allclose(est.qd, w, atol=1e-3)


def test_arimoto_holds_gravity_at_rest() -> None:
    cfg = load_config()
    arm = ArmModel.from_config(cfg.robot)
    ctl = ArimotoController(arm, (10, 5, 2), (1, 0.5, 0.1))
    q = np.array([0.4, -0.2, 0.3])
    tau = ctl.torque(q, np.zeros(3), q)
    assert np.allclose(tau, arm.gravity_torque(q))
    tau = ctl.torque(q, np.array([1.0, 0, 0]), q + np.array([0.1, 0, 0]))
    assert tau[0] == pytest.approx(arm.gravity_torque(q)[0] + 10 * 0.1 - 1.0)


def test_fast_gravity_equals_the_arm_model() -> None:
    cfg = load_config()
    arm = ArmModel.from_config(cfg.robot)
    ctl = ArimotoController(arm, (1, 1, 1), (0, 0, 0))
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.uniform(-1.5, 1.5, 3)
        assert np.allclose(ctl.gravity_torque(q), arm.gravity_torque(q), atol=1e-12)
