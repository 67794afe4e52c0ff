"""The generalized-momentum contact observer (controller/safety/contact.py) and its arm model.

Model consistency with the simulated plant, the residual tracking an external torque, no detection in fast
free motion on a perturbed plant (the controller's model nominal), detection of a hand contact within 10 ms
of its onset, and contacted-link isolation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from controller.config import Config, load_config
from controller.control.actuator import MuscleModel
from controller.control.arm_model import ArmModel
from controller.control.estimator import JointEstimator
from controller.safety.contact import ContactDetector, MomentumObserver
from sim.plant.arm import SoftArmPlant
from sim.plant.contact import ObstacleSpec
from sim.plant.perturb import PERTURBATIONS, perturbed_config
from sim.runners.lockstep import LockstepRunner

CFG = load_config()
ARM = ArmModel.from_config(CFG.robot)


def test_mass_matrix_is_symmetric_positive_and_coriolis_identity() -> None:
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, qd = rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3)
        m = ARM.mass_matrix(q)
        assert np.allclose(m, m.T) and np.all(np.linalg.eigvalsh(m) > 0)
        c = ARM.coriolis_matrix(q, qd)
        h = 1e-6
        m_dot = (ARM.mass_matrix(q + h * qd) - ARM.mass_matrix(q - h * qd)) / (2 * h)
        n = m_dot - 2 * c
        assert np.allclose(n, -n.T, atol=1e-7)  # M_dot - 2C skew: the passivity property the observer uses
        assert np.allclose(c.T @ qd, ARM.coriolis_transpose_qd(q, qd), atol=1e-7)


def test_arm_model_dynamics_match_the_plant() -> None:
    """With the muscles empty, qdd of the plant = M^-1 (tau_ext - C qd - G) of the model."""
    plant = SoftArmPlant(CFG, q0=(0.3, -0.4, 0.5), qd0=(0.8, -0.6, 1.0), p0_bar=(0.0, 0.0))
    tau_ext = np.array([0.9, -0.4, 0.12])
    plant.set_external_torque(tau_ext)
    q, qd = plant.q, plant.qd
    dt = 2e-3
    plant.step(dt)
    qdd_plant = (plant.qd - qd) / dt
    qdd_model = np.linalg.solve(ARM.mass_matrix(q), tau_ext - ARM.coriolis_matrix(q, qd) @ qd - ARM.gravity_torque(q))
    assert np.allclose(qdd_plant, qdd_model, rtol=0.05, atol=0.3)


def _runner(cfg: Config, plant_cfg: Config | None = None, q0: tuple[float, float, float] = (0.0, 0.0, 0.0),
            **plant_kw: object) -> LockstepRunner:
    plant = SoftArmPlant(plant_cfg or cfg, q0=q0, **plant_kw)  # type: ignore[arg-type]
    r = LockstepRunner(cfg, plant=plant, record_s=20)
    r.start()
    return r


def test_residual_tracks_an_external_torque_and_isolates_the_link() -> None:
    cfg = replace(CFG, safety=replace(CFG.safety, reaction=("hold",)))
    r = _runner(cfg)
    try:
        s = r.service
        s.move_to((0.3, 0.2, 0.1))
        r.run(2.0)
        small = np.array([1.0, 0.5, 0.1])  # under every threshold: estimated, not a contact
        r.plant.set_external_torque(small)
        r.run(0.2)
        assert np.allclose(s.safety.residual, small, atol=0.25), s.safety.residual
        assert not s.safety.events
        r.plant.set_external_torque((6.0, 2.5, 0.0))  # a push on link 2: nothing on joint 3
        r.run(0.05)
        ev = s.safety.last_event
        assert ev is not None and ev.link == 1, ev
        assert s.safety.reaction == "hold"
        assert s.supervisor.events and "contact on link 2" in s.supervisor.events[-1][2]
    finally:
        r.close()


def test_isolation_picks_the_most_distal_loaded_joint() -> None:
    det = ContactDetector((1.0, 1.0, 1.0), 0.5, ARM.limits, 0.03)
    ev = det.update(0.0, np.array([5.0, 0.1, 0.05]), np.zeros(3))
    assert ev is not None and ev.link == 0
    det.reset()
    ev = det.update(0.0, np.array([5.0, 3.0, 1.2]), np.zeros(3))
    assert ev is not None and ev.link == 2
    # hysteresis: stays active until every joint is under half its threshold
    assert det.update(0.1, np.array([0.8, 0.2, 0.1]), np.zeros(3)) is None and det.active
    det.update(0.2, np.array([0.4, 0.2, 0.1]), np.zeros(3))
    assert not det.active
    # a joint at its hard stop is ignored (the stop's reaction is an external torque too)
    det.reset()
    assert det.update(0.0, np.array([5.0, 0.0, 0.0]), np.array([0.99, 0.0, 0.0])) is None


def test_observer_resets_on_nan_and_gaps() -> None:
    obs = MomentumObserver(ARM, MuscleModel.from_config(CFG.muscles, CFG.pressure), CFG.robot.damping_max_nms,
                           CFG.pressure.pt_max_bar, 100.0)
    z, p = np.zeros(3), np.full(3, 2.0)
    obs.update(0.0, z, z, p, p)
    obs.update(0.002, z, z, p, p)
    assert obs.initialised
    obs.update(0.004, z, z, np.array([np.nan, 2.0, 2.0]), p)
    assert not obs.initialised and np.all(obs.r == 0.0)
    obs.update(0.006, z, z, p, p)
    obs.update(0.5, z, z, p, p)  # a gap: restart, no jump
    assert np.all(obs.r == 0.0)


FULL_SPEED = [(0.9, 0.9, 0.9), (-0.9, -0.9, -0.9), (0.9, -0.9, 0.9), (-0.9, 0.9, -0.9), (0.0, 0.0, 0.0)]


@pytest.mark.parametrize("pert", PERTURBATIONS, ids=[p.name for p in PERTURBATIONS])
def test_no_detection_in_fast_free_motion_on_a_perturbed_plant(pert: object) -> None:
    """The controller's model nominal, the plant's masses, muscle force and valve lag off by up to 20 / 15 / 50 %,
    full-speed moves across the workspace: no contact is detected."""
    r = _runner(CFG, perturbed_config(CFG, pert))  # type: ignore[arg-type]
    try:
        for q in FULL_SPEED:
            r.service.move_to(q)
            r.run(2.2)
        res = np.abs(r.recorder.series("residual"))
        assert not r.service.safety.events, r.service.safety.events
        assert r.service.safety.reaction == ""
        assert np.all(res.max(axis=0) < np.asarray(CFG.safety.contact_threshold_nm))
    finally:
        r.close()


@pytest.mark.parametrize("pert", [PERTURBATIONS[0], PERTURBATIONS[1], PERTURBATIONS[6]],
                         ids=["nominal", "heavy-weak", "light-strong-slow"])
def test_hand_contact_detected_within_10_ms(pert: object) -> None:
    """The arm swings into a resting ISO hand (0.6 kg, 75 N/mm on a kinematic mount); detection follows the
    first touch (> 1 N) within 10 ms."""
    r = _runner(CFG, perturbed_config(CFG, pert), q0=(0.6, 0.2, 0.1))  # type: ignore[arg-type]
    try:
        p = ARM.joint_positions(np.array([0.0, 0.0, 0.0]))
        centre = 0.5 * (p[2] + p[3]) + np.array([0.02 + 0.045, 0.0])  # beside link 3 when the arm is upright
        hand = r.plant.add_obstacle(ObstacleSpec("circle", 0.045, 0.0, (float(centre[0]), float(centre[1])), 0.0,
                                                 0.6, 75e3, 50.0))
        r.service.move_to((-0.6, -0.2, -0.1))
        r.run(2.0)
        t, f = hand.history.arrays()
        touch = np.flatnonzero(f > 1.0)
        assert touch.size, "the arm did not reach the hand"
        t_touch = float(t[touch[0]])
        events = [e for e in r.service.safety.events if "link" in e]
        assert events, f"no detection (peak force {f.max():.0f} N)"
        assert 0.0 <= events[0]["t"] - t_touch <= 0.010, (events[0], t_touch)
        assert events[0]["link"] >= 2  # 1-based: link 2 or 3 (the hand sits beside link 3)
    finally:
        r.close()


def test_a_single_displaced_sample_is_not_a_contact_but_two_are() -> None:
    """A sample taken at a displaced instant (bus or board jitter) gives a one-sample spike and then one of the
    other sign; ``contact_confirm_samples`` = 2 needs two consecutive samples of the same sign over the
    threshold. A cycle without a new encoder sample (same sample time) does not count as a second one."""
    det = ContactDetector((1.0, 1.0, 1.0), 0.5, ARM.limits, 0.03, confirm_samples=2)
    z = np.zeros(3)
    assert det.update(0.000, np.array([3.0, 0.0, 0.0]), z, 0.000) is None
    assert det.update(0.002, np.array([-1.5, 0.0, 0.0]), z, 0.002) is None  # other sign: not confirmed
    assert det.update(0.004, np.array([0.2, 0.0, 0.0]), z, 0.004) is None
    assert det.update(0.006, np.array([2.0, 0.0, 0.0]), z, 0.006) is None
    assert det.update(0.008, np.array([2.0, 0.0, 0.0]), z, 0.006) is None  # no new sample: still one
    ev = det.update(0.010, np.array([2.2, 0.0, 0.0]), z, 0.010)
    assert ev is not None and ev.joint == 0 and det.active
    one = ContactDetector((1.0, 1.0, 1.0), 0.5, ARM.limits, 0.03)  # confirm 1: the old behaviour
    assert one.update(0.0, np.array([3.0, 0.0, 0.0]), z, 0.0) is not None
    with pytest.raises(ValueError):
        ContactDetector((1.0, 1.0, 1.0), 0.5, ARM.limits, 0.03, confirm_samples=0)


class _PointMasses(MomentumObserver):
    """Three independent point masses (p = m qd, beta = the applied torque): the observer's discretisation
    and its gap bridging, without the arm model."""

    M = 0.3

    def momentum_terms(self, q: list[float], qd: list[float], p_ag: list[float],
                       p_ant: list[float]) -> tuple[list[float], list[float], list[float], list[float]]:
        return [self.M * x for x in qd], list(p_ag), list(p_ag), [0.0] * len(qd)


def _toy(settle_s: float) -> _PointMasses:
    return _PointMasses(ARM, MuscleModel.from_config(CFG.muscles, CFG.pressure), CFG.robot.damping_max_nms,
                        CFG.pressure.pt_max_bar, 100.0, gap_s=0.005, settle_s=settle_s)


def _feed(obs: MomentumObserver, stamps: list[float], actual: list[float], u: float,
          ext: Callable[[float], float]) -> list[float]:
    """Masses driven by u plus ext(t) from rest; sample k of the position is taken at actual[k] and stamped
    stamps[k]; the velocity is the loop's estimate from those samples (JointEstimator, as in the service)."""
    ts = np.linspace(0.0, max(actual), 40001)
    vel, pos = np.zeros_like(ts), np.zeros_like(ts)
    for i in range(1, ts.size):  # the true motion on a fine grid
        h = ts[i] - ts[i - 1]
        vel[i] = vel[i - 1] + (u + ext(ts[i - 1])) / _PointMasses.M * h
        pos[i] = pos[i - 1] + 0.5 * (vel[i] + vel[i - 1]) * h
    est = JointEstimator(3, CFG.control.velocity_filter_hz)
    out = []
    for st, at in zip(stamps, actual, strict=True):
        est.update(np.full(3, float(np.interp(at, ts, pos))), st)
        r = obs.update(st, est.q, est.qd, np.full(3, u), np.zeros(3))
        out.append(float(r[0]))
    return out


def test_observer_bridges_a_feedback_gap_and_the_late_samples_after_it() -> None:
    """After a stall the first samples were taken late (here 1 ms after their stamps, the velocity ramping):
    differenced over 2 ms that reads as a large external torque; bridged over ``settle_s`` it is small. A
    constant external torque that starts during the bridge is still estimated afterwards."""
    dt = 0.002
    before = [k * dt for k in range(20)]
    after = [0.050 + k * dt for k in range(30)]  # 12 ms without a sample, then samples again
    stamps = before + after
    actual = before + [t + (0.001 if i < 3 else 0.0) for i, t in enumerate(after)]
    free = lambda t: 0.0  # noqa: E731
    naive = _feed(_toy(0.0), stamps, actual, 2.0, free)
    bridged = _feed(_toy(0.012), stamps, actual, 2.0, free)
    assert max(abs(x) for x in naive) > 1.0  # the late samples look like a torque
    assert max(abs(x) for x in bridged) < 0.1 * max(abs(x) for x in naive)
    pushed = _feed(_toy(0.012), stamps, stamps, 2.0, lambda t: 1.5 if t >= 0.052 else 0.0)
    assert pushed[-1] == pytest.approx(1.5, rel=0.05)
    # a residual held through a bridge keeps the time it was computed at: the detector's confirmation does
    # not count the held value as a second sample (a spike just before a gap would otherwise confirm itself)
    obs = _toy(0.012)
    z, u = np.zeros(3), np.full(3, 2.0)
    for k in range(5):
        obs.update(k * dt, z, np.full(3, 0.01 * k), u, z)
    held, t_held = obs.r.copy(), obs.r_time
    assert t_held == pytest.approx(4 * dt)
    obs.update(0.030, z, np.full(3, 0.2), u, z)  # after a gap: bridging, r held
    assert obs.r_time == t_held and np.array_equal(obs.r, held)
    obs.update(0.050, z, np.full(3, 0.3), u, z)  # the bridge closes: a new residual
    assert obs.r_time == pytest.approx(0.050)


def test_sync_is_stamped_when_it_is_sent() -> None:
    """In real time the service stamps the SYNC (and so the encoder sample answering it) with its clock read
    just before sending, not with the cycle's wake-up time: a stall in between must not make the sample look
    older than it is."""
    r = _runner(CFG)
    try:
        r.service.sync_clock = lambda: r.t + 0.0007  # as if the SYNC left 0.7 ms after the wake-up
        r.run(0.1)
        assert r.service.estimator.stamp == pytest.approx(r.t - r.period + 0.0007, abs=1e-9)
    finally:
        r.close()


def test_observer_estimates_the_inertial_torque_beside_the_residual() -> None:
    """``inertial`` is M qdd + C qd as read from the motion: for point masses driven by u plus an external
    torque it follows u + ext, while r follows ext alone (so inertial - r is the model's own torque)."""
    dt = 0.002
    stamps = [k * dt for k in range(120)]
    obs = _toy(0.0)
    _feed(obs, stamps, stamps, 2.0, lambda t: 0.0)
    assert obs.inertial[0] == pytest.approx(2.0, rel=0.02) and abs(obs.r[0]) < 0.02
    obs = _toy(0.0)
    _feed(obs, stamps, stamps, 2.0, lambda t: 1.5)
    assert obs.inertial[0] == pytest.approx(3.5, rel=0.02) and obs.r[0] == pytest.approx(1.5, rel=0.02)


def test_dynamic_threshold_grows_with_the_inertial_torque() -> None:
    """eps = 0.2: while the arm accelerates (inertial torque 10 Nm on joint 1) a residual of 1.5x the static
    threshold is what a 20 % inertia error leaves, not a contact; the same residual at rest is one."""
    z = np.zeros(3)
    r = np.array([1.5, 0.0, 0.0])
    det = ContactDetector((1.0, 1.0, 1.0), 0.5, ARM.limits, 0.03, confirm_samples=3, inertia_uncertainty=0.2)
    for k in range(6):
        assert det.update(0.002 * k, r, z, 0.002 * k, np.array([10.0, 0.0, 0.0])) is None
    assert det.on[0] == pytest.approx(3.0)
    still = ContactDetector((1.0, 1.0, 1.0), 0.5, ARM.limits, 0.03, confirm_samples=3, inertia_uncertainty=0.2)
    evs = [still.update(0.002 * k, r, z, 0.002 * k, z) for k in range(3)]
    assert evs[:2] == [None, None] and evs[2] is not None
    # an impact raises the inertial estimate with the residual (the contact torque is in both): the threshold
    # is the least of the last confirm_samples samples', i.e. the free motion's just before the impact
    hit = ContactDetector((1.0, 1.0, 1.0), 0.5, ARM.limits, 0.03, confirm_samples=3, inertia_uncertainty=0.2)
    for k in range(5):
        hit.update(0.002 * k, np.array([0.2, 0.0, 0.0]), z, 0.002 * k, np.array([2.0, 0.0, 0.0]))
    evs = [hit.update(0.010 + 0.002 * k, np.array([x, 0.0, 0.0]), z, 0.010 + 0.002 * k, np.array([x, 0.0, 0.0]))
           for k, x in enumerate((2.0, 3.0))]
    assert evs[0] is None and evs[1] is not None
    assert hit.on[0] == pytest.approx(1.4)  # 1 + 0.2 * 2 Nm, not 1 + 0.2 * 3 Nm
    with pytest.raises(ValueError):
        ContactDetector((1.0, 1.0, 1.0), 0.5, ARM.limits, 0.03, inertia_uncertainty=1.0)


def test_an_impact_is_confirmed_at_its_second_rising_sample() -> None:
    """confirm_samples = 3: a residual still rising at its second sample over the threshold, with the two adding
    up to 3 thresholds, is an impact and confirmed there; two samples that do not rise, or do not add up,
    wait for the third; a spike followed by the other sign never confirms."""
    z = np.zeros(3)

    def run(xs: tuple[float, ...]) -> int | None:
        det = ContactDetector((1.0, 1.0, 1.0), 0.5, ARM.limits, 0.03, confirm_samples=3)
        for k, x in enumerate(xs):
            if det.update(0.002 * k, np.array([x, 0.0, 0.0]), z, 0.002 * k) is not None:
                return k
        return None

    assert run((1.2, 2.0, 0.0)) == 1            # rising, 3.2 thresholds: an impact
    assert run((2.0, 1.6, 1.5)) == 2            # falling: the third sample confirms
    assert run((1.2, 1.4, 1.5)) == 2            # rising but only 2.6 thresholds: the third
    assert run((5.0, -3.0, 0.5, 0.2)) is None   # a displaced sample's spike
    assert run((-1.2, -2.5)) == 1               # either sign
