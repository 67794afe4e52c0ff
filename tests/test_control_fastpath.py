"""The loop's scalar fast paths give exactly (bit for bit) what their numpy references give."""

from __future__ import annotations

import math

import numpy as np

from controller.config import load_config
from controller.control.actuator import MuscleModel
from controller.control.arimoto import ArimotoController
from controller.control.arm_model import ArmModel
from controller.control.estimator import JointEstimator


def test_muscle_command_into_equals_command() -> None:
    c = load_config()
    m = MuscleModel.from_config(c.muscles, c.pressure)
    rng = np.random.default_rng(1)
    ag, ant, tq = np.zeros(3), np.zeros(3), np.zeros(3)
    n_sat = 0
    for _ in range(3000):
        q, tau, pt = rng.uniform(-1.5, 1.5, 3), rng.uniform(-20, 20, 3), rng.uniform(-1, 12, 3)
        ref = m.command(q, tau, pt)
        bits = m.command_into(q, tau, pt, ag, ant, tq)
        assert np.array_equal(ref.p_ag_bar, ag) and np.array_equal(ref.p_ant_bar, ant)
        assert np.array_equal(ref.torque_nm, tq)
        assert bits == int(np.dot(ref.saturated, (1, 2, 4)))
        n_sat += bits != 0
    assert 0 < n_sat < 3000  # both saturated and unsaturated cases were exercised
    q, tau, pt = np.array([0.1, np.nan, 0.0]), np.array([1.0, 0.0, np.nan]), np.full(3, 5.0)
    ref = m.command(q, tau, pt)
    m.command_into(q, tau, pt, ag, ant, tq)
    assert np.array_equal(np.isnan(ref.p_ag_bar), np.isnan(ag))


def test_arimoto_scalar_equals_vector() -> None:
    c = load_config()
    arm = ArmModel.from_config(c.robot)
    ctl = ArimotoController(arm, c.control.kp_nm_per_rad, c.control.kd_nms_per_rad)
    rng = np.random.default_rng(2)
    for _ in range(2000):
        q, qd, ref = rng.uniform(-1.5, 1.5, (3, 3))
        a = ctl.torque(q, qd, ref).copy()
        ga = ctl.gravity.copy()
        b = ctl.torque_vector(q, qd, ref)
        assert np.array_equal(a, b) and np.array_equal(ga, ctl.gravity)
    assert np.allclose(ctl.gravity_torque(q), arm.gravity_torque(q), atol=1e-12)


def test_estimator_matches_vector_filter() -> None:
    est = JointEstimator(3, 25.0)
    rng = np.random.default_rng(3)
    q_ref, qd_ref, stamp = None, np.zeros(3), 0.0
    w = 2.0 * math.pi * 25.0
    for i in range(500):
        stamp += 0.001 * (1 + (i % 7 == 0))  # a dropped sample now and then
        meas = tuple(rng.uniform(-1, 1, 3))
        est.update(meas, stamp)
        if q_ref is None:
            q_ref = np.array(meas)
        else:
            dt = 0.001 * (1 + (i % 7 == 0))
            raw = (np.array(meas) - q_ref) / dt
            qd_ref = qd_ref + (1.0 - math.exp(-w * dt)) * (raw - qd_ref)
            q_ref = np.array(meas)
        assert np.allclose(est.qd, qd_ref, rtol=1e-12, atol=1e-12) and np.array_equal(est.q, q_ref)
