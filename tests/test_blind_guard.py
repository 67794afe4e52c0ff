"""Vision lost (issue 20): the softest holding pressure, the sensitive contact float, the bounded retreat."""

from __future__ import annotations

import math

import numpy as np

from controller.config import load_config
from controller.control.actuator import MuscleModel
from controller.control.arm_model import ArmModel
from controller.perception.arm_depth import arm_segments
from controller.perception.bodies import capsule_nearest
from controller.perception.cobstacle import BodyTrack, CObstacleSnapshot, grid_axes
from controller.perception.growth import cspace_levers
from controller.safety.blind_guard import (
    CLEAR_S,
    HOLD_MARGIN,
    RETRACT_SPEED_MPS,
    BlindContact,
    Retreat,
    body_clearance,
    cspace_distance,
    holding_pt,
    measure_approach,
    occupied_at,
    remembered_bodies,
)

CFG = load_config()
ARM = ArmModel.from_config(CFG.robot)
MUS = MuscleModel.from_config(CFG.muscles, CFG.pressure)
PT_MAX = CFG.pressure.pt_max_bar


def test_holding_pt_is_the_softest_pressure_that_still_gives_the_torque() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.uniform(-0.8, 0.8, 3) * ARM.limits
        tau = ARM.gravity_torque(q)
        pt = holding_pt(MUS, q, tau, PT_MAX)
        assert np.all(pt <= PT_MAX) and np.all(pt >= 0.1 * PT_MAX - 1e-12)
        cmd = MUS.command(q, tau, pt)
        assert not cmd.saturated.any() and np.allclose(cmd.torque_nm, tau, atol=1e-9)
        # below the margin's share it can no longer hold (where the floor / cap did not set it)
        free = (pt > 0.1 * PT_MAX + 1e-9) & (pt < PT_MAX - 1e-9)
        if free.any():
            low = MUS.command(q, tau, pt / HOLD_MARGIN * 0.9)
            assert low.saturated[free].all()


def _contact(scale: float = 0.75) -> BlindContact:
    s = CFG.safety
    return BlindContact(ARM, MUS, CFG.robot.damping_max_nms, PT_MAX, s.observer_gain_per_s, s.contact_threshold_nm,
                        s.contact_release_ratio, scale, s.contact_limit_margin_rad)


def test_blind_contact_floats_on_a_residual_over_the_scaled_threshold_and_clears_after_a_while() -> None:
    bc = _contact(0.5)
    th = np.asarray(CFG.safety.contact_threshold_nm)
    q, z = np.zeros(3), np.zeros(3)
    t = 0.0
    below = np.array([0.0, 0.0, 0.4 * th[2]])   # under half the configured threshold: nothing
    assert not bc.update(t, q, z, z, z, below)
    over = np.array([0.0, 0.0, 0.6 * th[2]])    # over half of it (not over the configured one): floats
    t += 0.002
    assert bc.update(t, q, z, z, z, over) and bc.contacts == 1 and bc.last_event is not None
    # still pressed: floats; released (under the release level): floats for CLEAR_S more, then holds
    for _ in range(200):
        t += 0.002
        assert bc.update(t, q, z, z, z, over)
    t_rel = t + 0.002
    while t < t_rel + CLEAR_S - 0.01:
        t += 0.002
        assert bc.update(t, q, z, z, z, z)
    for _ in range(20):
        t += 0.002
        bc.update(t, q, z, z, z, z)
    assert not bc.floating and bc.contacts == 1


def test_blind_contact_runs_its_own_observer_when_the_safety_layer_has_none() -> None:
    bc = _contact()
    q, z = np.zeros(3), np.zeros(3)
    pt = np.full(3, 0.5 * PT_MAX)
    assert not bc.update(0.0, q, z, pt / 2, pt / 2, None)
    assert bc._own is not None
    bc.reset()
    assert bc._own is None and not bc.floating


def _slab(lo: float, hi: float, stamp: float, n: int = 16) -> CObstacleSnapshot:
    """Occupied where q3 is in (lo, hi), any q1, q2."""
    axes = grid_axes(ARM.limits, n)
    occ = np.zeros((n, n, n), dtype=bool)
    occ[:, :, (axes[2] > lo) & (axes[2] < hi)] = True
    return CObstacleSnapshot(occ, axes, stamp, int(stamp * 1000))


def test_cspace_approach_is_measured_at_the_same_q_and_only_when_it_closed_in() -> None:
    q = np.array([0.1, -0.2, 0.0])
    cell = 2.0 / 16
    hist = [_slab(0.6, 0.9, 1.0), _slab(0.5, 0.8, 1.1), _slab(0.35, 0.65, 1.2)]  # coming down q3 at 1.25 rad/s
    a = measure_approach(hist, q)
    assert a is not None
    assert a.away[2] < -0.99  # away from it: towards smaller q3
    d0, _ = cspace_distance(hist[0], q)
    d1, _ = cspace_distance(hist[-1], q)
    assert math.isclose(a.rate_cells_s, (d0 - d1) / 0.2) and 0.25 / cell / 0.2 * 0.5 < a.rate_cells_s
    assert measure_approach([_slab(0.5, 0.8, 1.0), _slab(0.5, 0.8, 1.2)], q) is None  # standing still
    assert measure_approach([_slab(0.35, 0.65, 1.0), _slab(0.6, 0.9, 1.2)], q) is None  # going away
    empty = CObstacleSnapshot.empty(grid_axes(ARM.limits, 16), 1.0)
    assert measure_approach([empty, _slab(0.35, 0.65, 1.2)], q) is None  # only appeared: no rate to follow
    assert measure_approach([_slab(0.5, 0.8, 1.15), _slab(0.35, 0.65, 1.2)], q) is None  # baseline too short
    assert measure_approach(hist[-1:], q) is None


def test_retreat_is_bounded_by_joint_speed_travel_limits_and_remembered_obstacles() -> None:
    q = np.array([0.1, -0.2, 0.0])
    hist = [_slab(0.6, 0.9, 1.0), _slab(0.35, 0.65, 1.2)]
    levers = cspace_levers(ARM)
    vmax = np.asarray(CFG.control.max_velocity_radps)
    rt = Retreat(ARM, vmax, 0.05, levers)
    rt.enter(1.3, hist, q)
    assert rt.active and rt.rate[2] < 0.0 and np.all(np.abs(rt.rate) <= vmax + 1e-12)
    h, t, moved = q.copy(), 1.3, []
    while rt.active and t < 3.0:
        t += 0.002
        step = rt.step(t, h)
        moved.append(step)
        h += step
    travel = float(np.sum(levers * np.abs(h - q)))
    assert travel <= 0.05 + 1e-9 and travel > 0.04  # it went, and stopped at its bound
    assert h[2] < q[2] and np.max(np.abs(h[:2] - q[:2])) < 0.5 * abs(h[2] - q[2])  # mostly down q3
    # a remembered obstacle in the way ends it at once
    rt.enter(1.3, hist, q)
    assert np.allclose(rt.step(1.302, q, blocked=lambda x: x[2] < q[2]), 0.0) and not rt.active
    # a joint limit ends it
    near = np.array([0.1, -0.2, -(ARM.limits[2] - 0.051)])
    rt.enter(1.3, [_slab(-0.5, -0.2, 1.0), _slab(-0.75, -0.45, 1.2)], near)
    assert rt.active and rt.rate[2] < 0.0  # away from the slab above: down, towards the limit ...
    h, t = near.copy(), 1.3
    while rt.active and t < 3.0:
        t += 0.002
        h += rt.step(t, h)
    assert not rt.active and h[2] >= -(ARM.limits[2] - 0.05) - 1e-12  # ... and it stops short of it
    far = Retreat(ARM, vmax, 10.0, levers)
    far.enter(1.3, hist, q)
    h, t = q.copy(), 1.3
    while far.active and t < 20.0:
        t += 0.002
        h += far.step(t, h)
    assert h[2] >= -(ARM.limits[2] - 0.05) - 1e-9 and not far.active


def _drive(rt: Retreat, q: np.ndarray, t: float, t_end: float, levers: np.ndarray,
           vmax: np.ndarray) -> tuple[np.ndarray, float, list[float]]:
    """Step the hold point from q at 500 Hz while rt moves it (until t_end): where it ends, when, and its
    Cartesian-bound speeds; every step within the joint speed limits."""
    h, speeds = q.copy(), []
    while rt.active and t < t_end:
        t += 0.002
        step = rt.step(t, h)
        speeds.append(float(np.sum(levers * np.abs(step))) / 0.002)
        assert np.all(np.abs(step) <= vmax * 0.002 + 1e-12)
        h += step
    return h, t, speeds


def test_retract_after_a_float_goes_along_the_push_bounded_then_holds() -> None:
    """After a blind float the hold point moves on along the residual (the way the body pushed the arm) at the
    Cartesian speed bound, for the given distance, within the whole loss's travel budget and the limits."""
    q = np.array([0.1, -0.2, 0.0])
    levers = cspace_levers(ARM)
    vmax = np.asarray(CFG.control.max_velocity_radps)
    rt = Retreat(ARM, vmax, 0.15, levers)
    rt.enter(1.0, [], q, measure=False)
    assert not rt.active
    push = (0.4, -0.3, 0.05)
    assert rt.retract(1.0, push, 0.1) and rt.active and rt.retracting
    h, t, speeds = _drive(rt, q, 1.0, 3.0, levers, vmax)
    d = h - q
    assert np.all(np.sign(d) == np.sign(push)), "along the push, joint by joint"
    assert np.allclose(d / np.linalg.norm(d), np.asarray(push) / np.linalg.norm(push), atol=1e-9)
    assert 0.09 < rt.travel_m <= 0.1 + 1e-9 and max(speeds) <= RETRACT_SPEED_MPS + 1e-9
    assert not rt.active and np.allclose(rt.step(t + 0.01, h), 0.0), "then it holds"
    # the loss's budget (0.15 m) bounds the next retract; then none is left
    assert rt.retract(t, (-0.2, 0.0, 0.0), 0.1)
    while rt.active and t < 6.0:
        t += 0.002
        h += rt.step(t, h)
    assert rt.travel_m <= 0.15 + 1e-9 and rt.travel_m > 0.14
    assert not rt.retract(t, (-0.2, 0.0, 0.0), 0.1)
    # no direction, no distance: nothing
    fresh = Retreat(ARM, vmax, 0.15, levers)
    fresh.enter(0.0, [], q, measure=False)
    assert not fresh.retract(0.0, (0.0, 0.0, 0.0), 0.1) and not fresh.retract(0.0, push, 0.0)
    assert not fresh.retract(0.0, (math.nan, 0.1, 0.0), 0.1)
    # leaving a remembered obstacle's cells is allowed; entering new ones ends it
    assert fresh.retract(0.0, push, 0.1)
    assert np.any(fresh.step(0.002, q, blocked=lambda x: True) != 0.0), "inside one already: keep getting out"
    assert np.allclose(fresh.step(0.004, q, blocked=lambda x: bool(x[0] > q[0])), 0.0) and not fresh.active


def test_occupied_at_reads_the_nearest_cell() -> None:
    s = _slab(0.35, 0.65, 1.0)
    assert occupied_at(s, np.array([0.0, 0.0, 0.5])) and not occupied_at(s, np.array([0.0, 0.0, 0.0]))


def _track(pos: tuple[float, float, float], dist: float) -> BodyTrack:
    return BodyTrack(1, pos, (0.0, 0.0, 0.0), 0.01, 0.1, pos, dist, 2, 0.0, 100, 5)


def test_remembered_bodies_are_the_tracks_within_range_and_none_on_a_degraded_split() -> None:
    base = _slab(0.35, 0.65, 1.0)
    near, far = _track((-0.3, 0.8, 0.0), 0.3), _track((1.5, 1.5, 0.0), 1.6)
    snap = CObstacleSnapshot(base.occupied, base.axes, 1.0, tracks=(near, far))
    got = remembered_bodies(snap, 1.0)
    assert got.shape == (1, 3) and np.allclose(got[0], near.position)
    assert remembered_bodies(snap, 2.0).shape == (2, 3)
    degraded = CObstacleSnapshot(base.occupied, base.axes, 1.0, tracks=(near,), scene_status=("no_background",))
    assert remembered_bodies(degraded, 1.0).shape == (0, 3), "the table tracked as a body: no clearing from it"
    assert remembered_bodies(None, 1.0).shape == (0, 3) and remembered_bodies(snap, 0.0).shape == (0, 3)


def _potential(q: np.ndarray, bodies: np.ndarray) -> float:
    """The potential whose gradient body_clearance's direction is: the sum over bodies of -1/d."""
    s, radii = arm_segments(ARM, q), ARM.widths / 2.0
    return float(sum(-1.0 / max(capsule_nearest(b, s, radii)[0], 0.01) for b in bodies))


def test_body_clearance_is_the_surface_distance_and_its_direction_increases_it() -> None:
    rng = np.random.default_rng(5)
    for _ in range(30):
        q = rng.uniform(-0.6, 0.6, 3)
        bodies = np.c_[rng.uniform(-0.6, 0.6, (2, 1)), rng.uniform(0.2, 1.0, (2, 1)), np.zeros((2, 1))]
        d, g = body_clearance(ARM, q, bodies)
        segs, radii = arm_segments(ARM, q), ARM.widths / 2.0
        assert math.isclose(d, min(capsule_nearest(b, segs, radii)[0] for b in bodies), abs_tol=1e-12)
        if d < 0.01:
            continue
        step = 1e-4 * g / np.linalg.norm(g)
        assert _potential(q + step, bodies) > _potential(q, bodies), "the direction raises the weighted clearance"
    assert body_clearance(ARM, np.zeros(3), np.zeros((0, 3)))[0] == math.inf


def test_clear_moves_the_hold_point_away_from_a_still_body_until_clear_or_bounded() -> None:
    """A body standing next to the arm (not approaching: no rate for the retreat) when vision is lost: the
    hold point moves away from it at the Cartesian speed bound, re-aimed every step, until the arm is the
    given distance from it; the loss's travel budget, the joint limits and the remembered map bound it."""
    q = np.array([0.2, 0.1, 0.05])
    tip = ARM.joint_positions(q)[-1]
    body = np.array([[tip[0] + 0.12, tip[1] + 0.02, 0.0]])  # beside the tip, to the right
    levers = cspace_levers(ARM)
    vmax = np.asarray(CFG.control.max_velocity_radps)
    d0, _ = body_clearance(ARM, q, body)
    rt = Retreat(ARM, vmax, 0.5, levers)
    rt.enter(1.0, [], q, measure=False)
    assert rt.clear(1.0, body, q, d0 + 0.1) and rt.active and rt.clearing and rt.leading
    h, t, speeds = _drive(rt, q, 1.0, 5.0, levers, vmax)
    d1, _ = body_clearance(ARM, h, body)
    assert d0 + 0.1 <= d1 < d0 + 0.1 + 0.01, "it stops once clear by the distance asked"
    assert ARM.joint_positions(h)[-1][0] < tip[0], "away from the body: the tip went left"
    assert max(speeds) <= RETRACT_SPEED_MPS + 1e-9 and not rt.clearing
    # already that far: nothing; no bodies: nothing
    assert not rt.clear(t, body, h, d1 - 0.01) and not rt.clear(t, np.zeros((0, 3)), h, 1.0)
    # the travel budget bounds it
    small = Retreat(ARM, vmax, 0.03, levers)
    small.enter(1.0, [], q, measure=False)
    assert small.clear(1.0, body, q, 1.0)
    h, t, _s = _drive(small, q, 1.0, 5.0, levers, vmax)
    assert small.travel_m <= 0.03 + 1e-9 and not small.active
    # a remembered obstacle in the way ends it; a blind contact's retract replaces it
    rt.enter(1.0, [], q, measure=False)
    assert rt.clear(1.0, body, q, 1.0)
    assert np.allclose(rt.step(1.002, q, blocked=lambda x: bool(x[0] != q[0])), 0.0) and not rt.active
    assert rt.clear(1.0, body, q, 1.0) and rt.retract(1.0, (0.1, 0.0, 0.0), 0.05)
    assert rt.retracting and not rt.clearing


def test_the_bend_option_bends_a_straight_chain_while_clearing() -> None:
    """fallback_bend_rad: while clearing, joints 2..n are also turned on (their own sign) until each is bent by
    at least that much, within the same speed and travel bounds; without bodies to clear from nothing moves."""
    q = np.array([0.2, 0.02, -0.01])
    tip = ARM.joint_positions(q)[-1]
    body = np.array([[tip[0] + 0.3, tip[1] + 0.3, 0.0]])
    levers = cspace_levers(ARM)
    vmax = np.asarray(CFG.control.max_velocity_radps)
    rt = Retreat(ARM, vmax, 1.0, levers)
    rt.enter(0.0, [], q, measure=False)
    d0, _ = body_clearance(ARM, q, body)
    assert rt.clear(0.0, body, q, d0 - 0.01, bend_rad=0.2), "already clear of the body, but not bent: it moves"
    h, t, speeds = _drive(rt, q, 0.0, 10.0, levers, vmax)
    assert max(speeds) <= RETRACT_SPEED_MPS + 1e-9
    assert h[1] >= 0.2 and h[2] <= -0.2 and abs(h[0] - q[0]) < 1e-12, h
    assert h[1] < 0.2 + 0.01 and h[2] > -0.2 - 0.01, "and stops there"
    assert not rt.clear(t, np.zeros((0, 3)), q, 1.0, bend_rad=0.2)
