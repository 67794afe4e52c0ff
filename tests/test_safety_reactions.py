"""Contact reactions (hold / float / retract), the supervisor event, the flight-recorder dump and resuming;
speed and separation monitoring, PFL and pre-emptive softening (controller/safety/layer.py)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from numpy.typing import NDArray

from controller.config import Config, ConfigError, config_from_dict, load_config
from controller.control.actuator import MuscleModel
from controller.control.arm_model import ArmModel
from controller.control.trajectory import PointToPoint
from controller.safety.iso import ISO, impact_peak_force, pfl_max_speed
from controller.safety.layer import SafetyLayer
from controller.service.commands import Command
from controller.service.flight_recorder import FlightRecorder, ServiceTap
from controller.service.telemetry import decode, encode_state
from sim.runners.lockstep import LockstepRunner

CFG = load_config()
FloatArray = NDArray[np.float64]
PUSH = (8.0, 3.0, 0.0)  # a push on link 2, well above the thresholds


def _cfg(**safety: object) -> Config:
    return replace(CFG, safety=replace(CFG.safety, **safety))  # type: ignore[arg-type]


def _pushed(cfg: Config, push: tuple[float, float, float] = PUSH) -> LockstepRunner:
    r = LockstepRunner(cfg, q0=(0.0, 0.0, 0.0), record_s=20)
    r.start()
    r.service.move_to((0.5, 0.3, 0.2))
    r.run(0.5)  # under way
    r.plant.set_external_torque(push)
    r.run_until(lambda: r.service.safety.reacting, 0.1)
    assert r.service.safety.reacting, "the push was not detected"
    return r


@pytest.mark.parametrize("bad", [["hold", "retract"], ["float", "hold"], [], ["jump"]])
def test_reaction_config_is_validated(bad: list[str]) -> None:
    with pytest.raises(ConfigError):
        config_from_dict({"safety": {"reaction": bad}})


def test_hold_stops_the_reference_at_reaction_stiffness() -> None:
    r = _pushed(_cfg(reaction=("hold",), hold_escalate_s=0.0, resume_clear_s=0.0))
    try:
        s = r.service
        q_hold = s.trajectory.target.copy()
        r.run(0.2)
        assert s.safety.reaction == "hold"
        assert np.allclose(s.trajectory.target, q_hold) and np.allclose(s.trajectory.q_ref, q_hold)
        assert np.all(s.pt <= CFG.pressure.pt_max_bar * CFG.safety.reaction_stiffness_pct / 100 + 1e-9)
        s._sample(r.t)
        doc = decode(encode_state(s.telemetry.drain()[-1]))
        assert doc["reaction"] == "hold" and doc["contact"] is True and len(doc["residual_nm"]) == 3
        # the thresholds it judged by: the configured ones, grown by the inertial term, never below them
        thr = doc["contact_threshold_nm"]
        assert len(thr) == 3 and all(a >= b - 1e-3 for a, b in zip(thr, CFG.safety.contact_threshold_nm, strict=True))
        assert np.allclose(thr, s.safety.detector.on, atol=1e-3)
        ev = s.supervisor.events[-1]
        assert ev[1] == "contact" and "link 2" in ev[2] and "hold" in ev[2]
        assert s.status()["safety"]["reacting"] == "hold"
    finally:
        r.close()


def test_float_leaves_gravity_compensation_only_and_yields() -> None:
    r = _pushed(_cfg(reaction=("float",), resume_clear_s=0.0))
    try:
        s = r.service
        q0 = s.estimator.q.copy()
        r.run(0.3)
        assert s.safety.reaction == "float"
        assert np.allclose(s.tau, s.controller.gravity)
        assert s.estimator.q[0] - q0[0] > 0.05  # pushed along +q1 and nothing resists but the muscles' spring
    finally:
        r.close()


def test_retract_moves_along_the_residual_then_holds_and_a_pressed_hold_floats() -> None:
    # a push on joint 2 the arm can still resist at the reaction stiffness (joint 2's torque there ~2.8 Nm)
    r = _pushed(_cfg(reaction=("retract", "hold"), retract_rad=0.1, hold_escalate_s=0.2, resume_clear_s=0.0),
                push=(0.0, 2.5, 0.0))
    try:
        s = r.service
        q_det = s.estimator.q.copy()
        res = s.safety.residual.copy()
        goal = s.trajectory.target.copy()
        step = goal - q_det
        assert s.safety.reaction == "retract"
        assert float(step @ res) > 0.0 and np.linalg.norm(step) == pytest.approx(0.1, abs=0.01)
        seen = []
        for _ in range(400):
            r.step()
            if not seen or seen[-1] != s.safety.reaction:
                seen.append(s.safety.reaction)
        # retract ends by itself, the hold is still pressed after 0.2 s and lets go
        assert seen[:3] == ["retract", "hold", "float"], seen
    finally:
        r.close()


def test_resume_by_operator_and_automatically(tmp_path: Path) -> None:
    # operator: refused while pressed, accepted when clear, back to the interrupted target
    r = _pushed(_cfg(reaction=("hold",), hold_escalate_s=0.0, resume_clear_s=0.0))
    try:
        s = r.service
        s.submit(Command("resume"))
        r.step()
        assert s.safety.reacting and s.replies.put_count >= 1
        r.plant.set_external_torque((0.0, 0.0, 0.0))
        r.run_until(lambda: not s.safety.detector.active, 0.5)
        s.submit(Command("resume"))
        r.run(0.01)
        assert not s.safety.reacting
        assert np.allclose(s.trajectory.target, (0.5, 0.3, 0.2))
        r.run(2.0)
        assert np.max(np.abs(s.estimator.q - (0.5, 0.3, 0.2))) < 0.03
    finally:
        r.close()
    # automatic: clear for resume_clear_s, then the target again; the flight recorder dumped the contact
    cfg = _cfg(reaction=("hold",), hold_escalate_s=0.0, resume_clear_s=0.3)
    r = LockstepRunner(cfg, q0=(0.0, 0.0, 0.0), record_s=20)
    rec = FlightRecorder(tmp_path, 500.0, pre_s=0.2, post_s=0.1)
    r.service.flight = ServiceTap(rec, r.service)
    try:
        r.start()
        s = r.service
        s.move_to((0.5, 0.3, 0.2))
        r.run(0.5)
        r.plant.set_external_torque(PUSH)
        r.run(0.1)
        assert s.safety.reacting
        r.plant.set_external_torque((0.0, 0.0, 0.0))
        r.run(0.2)
        assert s.safety.reacting  # clear, but not yet for 0.3 s
        r.run(0.5)
        assert not s.safety.reacting
        assert any(e.get("resumed") == "clear" for e in s.safety.events)
        r.run(2.0)
        assert np.max(np.abs(s.estimator.q - (0.5, 0.3, 0.2))) < 0.03
        assert rec.flush(5.0)
        dumps = sorted(tmp_path.glob("*.json"))
        assert dumps and "contact" in json.loads(dumps[0].read_text())["reason"]
    finally:
        rec.close()
        r.close()


# ---------------------------------------------------------------------------------------------------- SSM etc.
def _layer(**safety: object) -> tuple[SafetyLayer, PointToPoint]:
    cfg = _cfg(**safety)
    arm = ArmModel.from_config(cfg.robot)
    layer = SafetyLayer(cfg, arm, MuscleModel.from_config(cfg.muscles, cfg.pressure), 0.002)
    traj = PointToPoint(cfg.control.max_velocity_radps, cfg.control.max_accel_radps2)
    traj.move_to((0.8, 0.0, 0.0), 0.0)
    return layer, traj


def _snap(sep: float | None, approach: float | None = None, link: int | None = None,
          min_d: float | None = None, status: tuple[str, ...] = ()) -> SimpleNamespace:
    return SimpleNamespace(separation_m=sep, approach_mps=approach, nearest_link=link, min_distance_m=min_d,
                           scene_status=status)


def _run_layer(layer: SafetyLayer, traj: PointToPoint, snap: object, seconds: float = 0.5) -> None:
    z, p = np.zeros(3), np.full(3, 2.5)
    for k in range(int(seconds / 0.002)):
        layer.step(k * 0.002, z, z, p, p, traj, snap, True)


def test_ssm_stops_below_the_protective_distance_and_resumes_above() -> None:
    layer, traj = _layer(ssm=True, pfl=False)
    v_h = 1.0
    sp0 = layer.protective_distance(0.0, v_h)
    # S_p(0) = v_h (T_r + T_s) + C + Z_d + Z_r, with T_r from the camera and loop figures
    c = CFG.camera
    t_r = c.latency_ms / 1e3 + 1 / c.rate_hz + CFG.safety.processing_s + 2 * 0.002 + CFG.plant.valve_dead_time_s
    assert layer.t_r == pytest.approx(t_r)
    s = CFG.safety
    assert sp0 == pytest.approx(v_h * (t_r + s.stopping_time_s) + s.intrusion_m + s.sensor_uncertainty_m
                                + s.robot_uncertainty_m)
    _run_layer(layer, traj, _snap(sp0 - 0.01, v_h))
    assert layer.ssm_state == "stop" and layer.speed_scale == 0.0 and traj.rate == 0.0
    _run_layer(layer, traj, _snap(sp0 + 0.05, v_h))
    assert layer.ssm_state == "limited" and 0.0 < layer.speed_scale < 1.0
    _run_layer(layer, traj, _snap(math.inf, None), 1.0)  # tracker ran, no body: clear
    assert layer.ssm_state == "clear" and layer.speed_scale == 1.0
    # the measured approach speed replaces v_h = 1.6; without it the default is used
    _run_layer(layer, traj, _snap(0.5, None))
    assert layer.s_p == pytest.approx(layer.protective_distance(0.0, 1.6))


def test_ssm_falls_back_to_the_nearest_seen_point_and_to_unknown() -> None:
    layer, traj = _layer(ssm=True, pfl=False)
    _run_layer(layer, traj, _snap(None, min_d=0.05))
    assert layer.ssm_state == "stop"  # nearest seen point at 5 cm with v_h = 1.6 m/s
    _run_layer(layer, traj, _snap(None, min_d=None), 1.0)
    assert layer.ssm_state == "unknown" and layer.speed_scale == pytest.approx(CFG.safety.unknown_speed_scale)
    _run_layer(layer, traj, None, 0.1)
    assert layer.ssm_state == "unknown"


def test_pfl_formula_and_cap() -> None:
    m_r = 0.4
    hand = ISO["hand"]
    mu = 1.0 / (1.0 / hand["mass_kg"] + 1.0 / m_r)
    v = pfl_max_speed("hand", m_r)
    assert v == pytest.approx(hand["transient_n"] / math.sqrt(mu * hand["stiffness_npm"]))
    assert impact_peak_force("hand", m_r, v) == pytest.approx(hand["transient_n"])
    # a heavier arm link or a stiffer region gives a lower speed
    assert pfl_max_speed("hand", 2.0) < v
    layer, traj = _layer(ssm=False, pfl=True, body_region="chest")
    _run_layer(layer, traj, _snap(2.0, 0.0, 2), 0.1)
    m_eff = ArmModel.from_config(CFG.robot).effective_mass(np.zeros(3), 2, 1.0)
    assert layer.speed_scale == pytest.approx(min(1.0, pfl_max_speed("chest", m_eff) / layer.v_nom))


def test_preemptive_softening_from_separation_and_time_to_contact() -> None:
    layer, traj = _layer(ssm=False, pfl=False, preemptive_stiffness=True, preempt_distance_m=0.2, preempt_ttc_s=0.3)
    pt = np.full(3, CFG.pressure.pt_max_bar)
    _run_layer(layer, traj, _snap(1.0, 0.1), 0.01)
    layer.limit(np.zeros(3), pt, np.zeros(3))
    assert np.all(pt == CFG.pressure.pt_max_bar)  # far and slow: untouched
    _run_layer(layer, traj, _snap(0.5, 2.0), 0.01)  # 0.5 m away at 2 m/s: 0.24 s to contact
    layer.limit(np.zeros(3), pt, np.zeros(3))
    assert np.all(pt < CFG.pressure.pt_max_bar)
    pt[:] = CFG.pressure.pt_max_bar
    _run_layer(layer, traj, _snap(0.02, 0.0), 0.01)  # touching distance: reaction stiffness
    layer.limit(np.zeros(3), pt, np.zeros(3))
    assert np.allclose(pt, layer.pt_react)
    # the nearest seen point alone (often the table) does not soften the arm, nor a separation from a
    # degraded static/dynamic split (no background: every seen point counts as a body)
    pt[:] = CFG.pressure.pt_max_bar
    _run_layer(layer, traj, _snap(0.02, 0.0, status=("no_background",)), 0.01)
    layer.limit(np.zeros(3), pt, np.zeros(3))
    assert np.all(pt == CFG.pressure.pt_max_bar)
    assert not layer.separation.measured
    _run_layer(layer, traj, _snap(None, min_d=0.02), 0.01)
    layer.limit(np.zeros(3), pt, np.zeros(3))
    assert np.all(pt == CFG.pressure.pt_max_bar)


def test_trajectory_rate_scales_the_profile() -> None:
    a = PointToPoint((1.0, 1.0, 1.0), (4.0, 4.0, 4.0))
    b = PointToPoint((1.0, 1.0, 1.0), (4.0, 4.0, 4.0))
    a.move_to((0.5, 0.0, 0.0), 0.0)
    b.move_to((0.5, 0.0, 0.0), 0.0)
    b.set_rate(0.5, 0.0)
    assert np.allclose(a.update(0.2), b.update(0.4))
    b.set_rate(0.0, 0.4)
    assert np.allclose(b.update(1.0), a.update(0.2))  # stopped on the path
    assert not b.done(5.0)
    b.set_rate(1.0, 1.0)
    assert np.allclose(b.update(1.3), a.update(0.5))


def test_check_config_warns_about_disabled_safety_functions(tmp_path: Path) -> None:
    from controller.config.perception import StaticBoxConfig
    from controller.safety.config_check import safety_notes, safety_warnings

    box = StaticBoxConfig("table", (-1.0, -1.0, -0.5), (1.0, -0.1, 0.5))
    on = replace(CFG, perception=replace(CFG.perception, enabled=True, static_boxes=(box,)),
                 stiffness=replace(CFG.stiffness, policy="cf_vst"),
                 safety=replace(CFG.safety, ssm=True, pfl=True, preemptive_stiffness=True))
    assert safety_warnings(on) == []
    for key in ("yield_to_bodies", "yield_near_standing", "yield_near_moving", "yield_near_lead"):  # on by default
        assert any(key in x for x in safety_warnings(replace(on, safety=replace(on.safety, **{key: False})))), key
    off = replace(on, safety=replace(on.safety, contact_detection=False, ssm=False))
    w = safety_warnings(off)
    assert any("contact_detection" in x for x in w) and not any("safety.ssm" in x for x in w)
    assert any("safety.ssm" in x for x in safety_notes(off)) and safety_notes(on) == []
    blind = replace(CFG, perception=replace(CFG.perception, enabled=False))
    assert any("perception.enabled" in x for x in safety_warnings(blind))
    # SSM without a static scene (no boxes, no learned background file): the table is a body
    bare = replace(on, perception=replace(on.perception, static_boxes=(), cache_dir=str(tmp_path)))
    assert any("no static scene for camera(s) cam0" in x for x in safety_warnings(bare))
    learned = tmp_path / "bg.npz"
    learned.write_bytes(b"x")  # the check is that one is in place; the service validates its content
    assert safety_warnings(replace(bare, perception=replace(bare.perception, background_file=str(learned)))) == []
    # a camera aimed past the arm does not see all of its workspace: the cells it misses are named
    aside = replace(on, camera=replace(on.camera, look_at_m=(0.6, 0.35, 0.0)),
                    perception=replace(on.perception, grid=8))
    (cov,) = [x for x in safety_warnings(aside) if "covers" in x]
    assert cov.startswith("camera cam0 covers ") and "whole workspace" in cov


def test_strike_bound_two_mass_model() -> None:
    """Without the hand's damper the two-mass strike peaks at v m_R sqrt(k / (m_H + m_R)) (closed form)."""
    from sim.experiments.strike import analytic_limp_peak

    v, m_h, m_r, k = 2.0, 0.6, 1.0, 75e3
    assert analytic_limp_peak(v, m_h, m_r, k, 0.0) == pytest.approx(v * m_r * math.sqrt(k / (m_h + m_r)), rel=1e-3)
    assert analytic_limp_peak(v, m_h, 2 * m_r, k, 0.0) > analytic_limp_peak(v, m_h, m_r, k, 0.0)


def test_shipped_defaults_are_the_measured_safe_ones() -> None:
    """The embedded defaults (= config/default.yaml) are the hand experiments' field, gains and policy, with
    perception, contact detection and the yield on, and check without a warning once a static scene is
    configured; the paper's set-up is stated apart."""
    from controller.config.perception import StaticBoxConfig
    from controller.safety.config_check import safety_warnings
    from sim.experiments.hand_scenario import POLICIES, hand_config
    from sim.experiments.paper import PAPER_KEYS, paper_config
    from sim.experiments.suite import HAND_CONFIG_KEYS

    d = Config()
    exp = hand_config(d, "md")
    pol, lo, hi = POLICIES["CF-VST"]
    exp = replace(exp, stiffness=replace(exp.stiffness, policy=pol, min_pct=lo, max_pct=hi))
    for key in HAND_CONFIG_KEYS:
        sec, name = key.split(".")
        assert getattr(getattr(d, sec), name) == getattr(getattr(exp, sec), name), key
    assert d.perception.enabled and d.safety.contact_detection and d.safety.yield_to_bodies
    # the one warning left is the deployment's first step: no static scene yet (softarm background learn)
    assert [w.split(" (")[0] for w in safety_warnings(d)] == ["no static scene for camera(s) cam0"]
    boxed = replace(d, perception=replace(d.perception, static_boxes=(StaticBoxConfig("table", (-1.0, -1.0, -0.5),
                                                                                     (1.0, -0.1, 0.5)),)))
    assert safety_warnings(boxed) == []
    paper = paper_config(d)
    assert not paper.cforce.taper and paper.stiffness.policy == "max" and not paper.safety.contact_detection
    w = safety_warnings(replace(paper, safety=replace(paper.safety, contact_detection=True)))
    for key in ("cforce.taper", "control.cforce_damping", "control.cforce_leash_rad", "stiffness.policy"):
        assert any(x.startswith(key) for x in w), key
    assert set(PAPER_KEYS) >= set(HAND_CONFIG_KEYS)


def test_ssm_carries_on_only_for_a_fast_measured_body_it_cannot_stop_for() -> None:
    """safety.ssm_carry_on_mps: a stop that cannot end before a fast body arrives is not made (the arm would
    brake in its path); a slow body, an unknown speed or a stop that can end in time still stop."""
    from controller.safety.layer import too_late_to_stop

    layer, traj = _layer(ssm=True, pfl=False, ssm_carry_on_mps=1.0)
    t_stop = layer.t_r + CFG.safety.stopping_time_s
    assert too_late_to_stop(0.5, 2.0, t_stop) and not too_late_to_stop(0.5, 0.5, t_stop)
    _run_layer(layer, traj, _snap(0.5, 2.0))
    assert layer.ssm_state == "carry_on" and layer.speed_scale == 1.0 and traj.rate == 1.0
    _run_layer(layer, traj, _snap(0.1, 0.5))  # slow: stop
    assert layer.ssm_state == "stop" and layer.speed_scale == 0.0
    _run_layer(layer, traj, _snap(0.5, None))  # speed unknown (1.6 assumed, not measured): stop
    assert layer.ssm_state == "stop"
    off, traj2 = _layer(ssm=True, pfl=False)
    _run_layer(off, traj2, _snap(0.5, 2.0))
    assert off.ssm_state == "stop"


def test_strike_warning_is_the_cameras_first_frame_of_the_motion() -> None:
    """The strike's warning: the first frame that can show the hand moving arrives one frame period plus the
    latency after it starts (worst phase) — not the first F_R, which a body at rest can already cause."""
    from sim.experiments.strike import camera_first_motion_s

    c = CFG.camera
    assert camera_first_motion_s(CFG, 0.5) == pytest.approx(0.5 + 1.0 / c.rate_hz + c.latency_ms / 1e3)
    fast = replace(CFG, camera=replace(c, rate_hz=90.0, latency_ms=15.0))
    assert camera_first_motion_s(fast, 0.5) < camera_first_motion_s(CFG, 0.5)


def _track_snap(sep: float, pos: tuple[float, float], vel: tuple[float, float]) -> SimpleNamespace:
    """A snapshot with one tracked body at ``pos`` moving at ``vel`` (world x-y), ``sep`` from the arm."""
    from controller.perception.cobstacle import BodyTrack

    speed = math.hypot(*vel)
    tr = BodyTrack(1, (pos[0], pos[1], 0.0), (vel[0], vel[1], 0.0), 0.01, 0.05, (pos[0], pos[1], 0.0), sep, 1,
                   speed, 200, 10)
    return SimpleNamespace(separation_m=sep, approach_mps=speed, nearest_link=1, min_distance_m=sep,
                           scene_status=(), tracks=(tr,), stamp=0.0)


def test_evasion_step_moves_the_point_off_the_bodys_path_or_carries_on() -> None:
    """evasion_step: a body heading for a point of the arm moves that point away from where the body will be
    (the point's own motion, J dq, has a positive component away from it); a task already taking it away
    carries on; a line that misses the arm stops nothing unless the task heads into it."""
    from controller.safety.layer import evasion_step, path_offset

    arm = ArmModel.from_config(CFG.robot)
    q = np.array([0.3, 0.4, 0.2])
    pts = arm.joint_positions(q)
    mid = 0.5 * (pts[1] + pts[2])  # the middle of link 2
    body = mid + np.array([-0.4, 0.0])
    v = np.array([1.0, 0.0])  # straight at it
    link, s, x, off = path_offset(arm, q, body, v)  # type: ignore[misc]
    assert link == 1 and np.hypot(*off) < 0.02
    what, dq = evasion_step(arm, q, body, v, 0.1, 0.15, np.zeros(3), 0.5)
    assert what == "evade" and dq is not None and 0.0 < np.max(np.abs(dq)) <= 0.5 + 1e-9
    moved = arm.point_jacobian(q, link, s) @ dq
    assert moved @ (x - (body + 0.1 * v)) > 0.0  # away from the predicted position
    # the task moves the point the same way: carry on, no new segment
    assert evasion_step(arm, q, body, v, 0.1, 0.15, dq, 0.5) == ("away", None)
    # moving away from the arm: nothing ahead of it
    assert evasion_step(arm, q, body, -v, 0.1, 0.15, np.zeros(3), 0.5) == ("off_path", None)
    # a line 0.3 m beside the arm's highest point: off the path, unless the task lifts the arm into it
    top = float(np.max(pts[:, 1]))
    far = np.array([-0.6, top + 0.3])
    assert evasion_step(arm, q, far, v, 0.1, 0.15, np.zeros(3), 0.5) == ("off_path", None)
    assert evasion_step(arm, q, far, v, 0.1, 0.15, -q, 0.5) == ("stop", None)  # straightening: up, into it


def test_ssm_evade_moves_off_a_moving_bodys_path_then_back_to_the_task() -> None:
    """safety.ssm_evade: where SSM would stop the arm for a moving body, the reference moves it off the body's
    path ('evade', full rate) or carries on when the task already takes it away ('away'); a slow body still
    gets the protective stop; once clear, the task's target comes back (the yield off: SSM alone)."""
    layer, traj = _layer(ssm=True, pfl=False, yield_to_bodies=False, ssm_evade=True)
    task = traj.target.copy()  # (0.8, 0, 0): the arm (at q = 0, straight up) turns left, its points go -x
    _run_layer(layer, traj, _track_snap(0.3, (-0.45, 0.45), (1.0, 0.0)), 0.1)  # from the left, against it
    assert layer.ssm_state == "evade" and layer.speed_scale == 1.0 and traj.rate == 1.0
    assert traj.target[0] < 0.0  # turning right: link 2's point moves +x, away from where the body goes
    _run_layer(layer, traj, _snap(math.inf), 0.1)  # gone: back to the task
    assert np.allclose(traj.target, task) and layer.ssm_state == "clear"
    layer, traj = _layer(ssm=True, pfl=False, yield_to_bodies=False, ssm_evade=True)
    _run_layer(layer, traj, _track_snap(0.3, (0.45, 0.45), (-1.0, 0.0)), 0.1)  # from the right: task runs away
    assert layer.ssm_state == "away" and np.allclose(traj.target, task) and layer.speed_scale == 1.0
    layer, traj = _layer(ssm=True, pfl=False, yield_to_bodies=False, ssm_evade=True)
    _run_layer(layer, traj, _track_snap(0.1, (-0.2, 0.45), (0.1, 0.0)), 0.1)  # slow: the stop stands
    assert layer.ssm_state == "stop" and layer.speed_scale == 0.0 and np.allclose(traj.target, task)
    off, traj2 = _layer(ssm=True, pfl=False)  # off by default: SSM stops
    _run_layer(off, traj2, _track_snap(0.3, (-0.45, 0.45), (1.0, 0.0)), 0.1)
    assert off.ssm_state == "stop" and np.allclose(traj2.target, task)



def test_yield_look_ahead_compares_going_on_with_standing() -> None:
    """arm_clearance is the segment distance less half the link width; yield_look_ahead follows the body at
    constant velocity and gives the least clearance going on with the task and standing."""
    from controller.safety.layer import arm_clearance, yield_look_ahead

    layer, traj = _layer(yield_to_bodies=True)
    arm = layer.arm
    q0 = np.zeros((1, 3))
    assert arm_clearance(arm, q0, np.array([[[-0.12, 0.45]]]))[0] == pytest.approx(0.12 - 0.5 * arm.widths[1])
    taus = np.linspace(0.0, 1.0, 11)
    stand = np.zeros((11, 3))
    left = traj.at(taus)  # the task turns the arm left (-x), 0 -> 0.8 rad on joint 1
    assert left.shape == (11, 3) and left[0, 0] == 0.0 and 0.0 < left[-1, 0] <= 0.8
    body = np.array([[-0.25, 0.2], [-0.25, 0.1]])
    up = np.array([0.0, 0.5])  # rising at x = -0.25 m, beside the standing arm
    go, st = yield_look_ahead(arm, left, stand, body, up, taus)
    assert st == pytest.approx(0.25 - 0.5 * float(arm.widths.max()), abs=0.03) and go < 0.0  # the task meets it
    go_r, st_r = yield_look_ahead(arm, -left, stand, body, up, taus)
    assert go_r >= st_r > 0.15  # turning right, away from it: no worse than standing
    at_arm = np.array([[-0.3, 0.45], [-0.4, 0.45]])
    go_c, st_c = yield_look_ahead(arm, left, stand, at_arm, np.array([0.5, 0.0]), taus)
    assert st_c <= 0.0 and st_c < go_c + 0.01  # coming straight at the arm: standing is no escape


def _body_snap(pos: tuple[float, float], vel: tuple[float, float], distance: float = 0.2,
               age: int = 10, body_vel: tuple[float, float] | None = None,
               approach: float | None = None) -> SimpleNamespace:
    from controller.perception.cobstacle import BodyTrack

    tr = BodyTrack(1, (pos[0], pos[1], 0.0), (vel[0], vel[1], 0.0), 0.01, 0.05, (pos[0], pos[1] - 0.1, 0.0),
                   distance, 1, approach, 200, age,
                   body_velocity=None if body_vel is None else (body_vel[0], body_vel[1], 0.0))
    return SimpleNamespace(separation_m=distance, approach_mps=None, nearest_link=1, min_distance_m=distance,
                           scene_status=(), tracks=(tr,), stamp=0.0)


def test_yield_to_bodies_stands_aside_then_resumes_the_task() -> None:
    """safety.yield_to_bodies: a body whose path the task would take the arm into: the reference stands where
    the arm is (the task's target kept for a contact reaction) and the task comes back once the body is gone;
    a body the task turns away from, a standing one and one that standing would not escape change nothing;
    on by default."""
    from controller.safety.contact import ContactEvent

    layer, traj = _layer(yield_to_bodies=True)
    task = traj.target.copy()
    rising = _body_snap((-0.25, 0.2), (0.0, 0.5))
    _run_layer(layer, traj, rising, 0.1)
    assert layer.yielding and layer.status()["yielding"]
    assert np.allclose(traj.target, 0.0, atol=0.05)  # stands where the arm is, not at the task's 0.8 rad
    _run_layer(layer, traj, _snap(math.inf), 0.01)  # gone: the task again
    assert not layer.yielding and np.allclose(traj.target, task)
    _run_layer(layer, traj, rising, 0.1)
    layer._on_contact(ContactEvent(0.2, 1, (6.0, 0.0, 0.0), 0), 0.2, np.zeros(3), traj)
    assert not layer.yielding and layer._saved_target is not None and np.allclose(layer._saved_target, task)
    for snap, target in ((rising, (-0.8, 0.0, 0.0)), (_body_snap((-0.25, 0.2), (0.0, 0.05)), task),
                         (_body_snap((-0.3, 0.45), (0.5, 0.0)), task)):
        other, traj2 = _layer(yield_to_bodies=True)
        traj2.move_to(target, 0.0)
        _run_layer(other, traj2, snap, 0.1)
        assert not other.yielding and np.allclose(traj2.target, target)
    assert CFG.safety.yield_to_bodies  # on by default (docs/safety.md "Shipped defaults")
    off, traj3 = _layer(yield_to_bodies=False)
    _run_layer(off, traj3, rising, 0.1)
    assert not off.yielding and np.allclose(traj3.target, task)


def test_yield_near_standing_backs_the_arm_off_a_standing_body_and_resumes() -> None:
    """safety.yield_near_standing: a standing body already inside S_p(0, 0) + Z_d of the arm, on the task's
    way: the reference backs the arm off it (towards S_p(0, 0) of clearance) instead of leaving it to the
    C-Force, and the task comes back once the body is gone; the same body farther away, seen only for two
    frames, or with the switch off, changes nothing."""
    from controller.safety.layer import arm_clearance

    layer, traj = _layer(yield_to_bodies=True, yield_near_standing=True)
    arm, task = layer.arm, traj.target.copy()
    p = (-0.04, 0.45)  # beside link 2 on the side the task turns the arm to (joint 1 -> 0.8 rad: to -x)
    clear0 = float(arm_clearance(arm, np.zeros((1, 3)), np.array([[p]]))[0])
    need = layer.protective_distance(0.0, 0.0)
    assert 0.0 < clear0 < need
    near = _body_snap(p, (0.0, 0.0), distance=clear0)
    _run_layer(layer, traj, near, 0.05)
    assert layer.yielding
    backed = float(arm_clearance(arm, traj.target[None, :], np.array([[p]]))[0])
    assert traj.target[0] < 0.0 and backed == pytest.approx(need, abs=0.01)  # away from it, to S_p(0, 0)
    _run_layer(layer, traj, _snap(math.inf), 0.01)  # gone: the task again
    assert not layer.yielding and np.allclose(traj.target, task)
    for snap in (_body_snap((-0.3, 0.45), (0.0, 0.0)),  # farther away
                 _body_snap(p, (0.0, 0.0), distance=clear0, age=2)):  # a newborn track: its speed is no evidence
        other, traj2 = _layer(yield_to_bodies=True, yield_near_standing=True)
        _run_layer(other, traj2, snap, 0.05)
        assert not other.yielding and np.allclose(traj2.target, task)
    assert CFG.safety.yield_near_standing  # on by default
    off, traj3 = _layer(yield_to_bodies=True, yield_near_standing=False)
    _run_layer(off, traj3, near, 0.05)
    assert not off.yielding and np.allclose(traj3.target, task)


def test_yield_reads_the_body_velocity_not_the_leading_patch_s() -> None:
    """The yield decides on the track's body velocity where it has one: the body that makes it stand aside
    when it moves (test above), with a patch velocity that says so but a body velocity of 0 (its nearest part
    changing as the arm moves, docs/perception.md "Body velocity"), is a standing body 20 cm away: no yield."""
    layer, traj = _layer(yield_to_bodies=True)
    _run_layer(layer, traj, _body_snap((-0.25, 0.2), (0.0, 0.5)), 0.1)
    assert layer.yielding
    layer, traj = _layer(yield_to_bodies=True)
    task = traj.target.copy()
    _run_layer(layer, traj, _body_snap((-0.25, 0.2), (0.0, 0.5), body_vel=(0.0, 0.0)), 0.1)
    assert not layer.yielding and np.allclose(traj.target, task)


def test_yield_near_moving_backs_the_arm_off_a_body_that_follows_it() -> None:
    """safety.yield_near_moving (with yield_near_standing): a body inside S_p(0, 0) + Z_d of the arm that
    follows it as the task turns it away: going on is no worse than standing, so the plain yield lets the task
    go on (the arm leashed to its reference, the body pushing through the field); with the switch the
    reference backs the arm off it, to S_p(0, 0) and more."""
    from controller.safety.layer import arm_clearance

    p, v = (-0.04, 0.45), (0.4, 0.0)  # beside link 2 on -x, following the arm to +x
    for on in (False, True):
        layer, traj = _layer(yield_to_bodies=True, yield_near_standing=True, yield_near_moving=on)
        traj.move_to((-0.8, 0.0, 0.0), 0.0)  # the task turns the arm to +x, away from the body
        task = traj.target.copy()
        clear0 = float(arm_clearance(layer.arm, np.zeros((1, 3)), np.array([[p]]))[0])
        need = layer.protective_distance(0.0, 0.0)
        assert 0.0 < clear0 < need
        _run_layer(layer, traj, _body_snap(p, v, distance=clear0), 0.05)
        if not on:
            assert not layer.yielding and np.allclose(traj.target, task)
            continue
        assert layer.yielding and layer.backing_off
        backed = float(arm_clearance(layer.arm, traj.target[None, :], np.array([[p]]))[0])
        assert traj.target[0] < 0.0 and backed >= need - 0.01, (traj.target, backed)
    assert CFG.safety.yield_near_moving  # on by default


def test_yield_leaves_stale_tracks_to_the_vision_lost_fallback() -> None:
    """A snapshot older than perception.stale_after_ms (the camera died): the yield lets go of the body it
    stood aside for instead of backing the arm off a body extrapolated from its last frame — the vision-lost
    fallback holds the arm then (docs/supervisor.md)."""
    layer, traj = _layer()
    p = (-0.04, 0.45)
    from controller.safety.layer import arm_clearance

    clear0 = float(arm_clearance(layer.arm, np.zeros((1, 3)), np.array([[p]]))[0])
    snap = _body_snap(p, (0.0, 0.0), distance=clear0)  # captured at t = 0
    _run_layer(layer, traj, snap, 0.05)
    assert layer.yielding and layer.backing_off
    z, pp = np.zeros(3), np.full(3, 2.5)
    t_stale = CFG.perception.stale_after_ms * 1e-3 + 0.01
    layer.step(t_stale, z, z, pp, pp, traj, snap, True)
    assert not layer.yielding and not layer.backing_off


def test_yield_near_lead_starts_the_back_off_by_what_the_body_closes_in_t_r() -> None:
    """safety.yield_near_lead: a body following the arm at 0.5 m/s, 9 cm away — beyond S_p(0, 0) + Z_d (7 cm)
    but within it plus 0.5 m/s x T_r: the back-off starts now; without the lead only once the body is at 7 cm."""
    from controller.safety.layer import arm_clearance

    p, v = (-0.11, 0.45), (0.5, 0.0)
    for lead in (True, False):
        layer, traj = _layer(yield_near_lead=lead)
        traj.move_to((-0.8, 0.0, 0.0), 0.0)  # the task turns the arm to +x, away from the body
        task = traj.target.copy()
        clear0 = float(arm_clearance(layer.arm, np.zeros((1, 3)), np.array([[p]]))[0])
        near = layer.protective_distance(0.0, 0.0) + CFG.safety.sensor_uncertainty_m
        assert near < clear0 < near + 0.5 * layer.t_r, (clear0, near, layer.t_r)
        _run_layer(layer, traj, _body_snap(p, v, distance=clear0, approach=0.5), 0.05)
        if lead:
            assert layer.backing_off and traj.target[0] < 0.0
        else:
            assert not layer.yielding and np.allclose(traj.target, task)
    assert CFG.safety.yield_near_lead  # on by default
