"""Self-filtering: the arm's own pixels disappear at any q, an obstacle in front of the arm stays."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from perception_helpers import small_config

from controller.perception.arm_depth import arm_segments, pose_reach_m, render_arm
from controller.perception.mapper import CObstacleMapper
from controller.perception.precompute import build_index, geometry_from_config
from controller.perception.selffilter import within_reach
from sim.scene.camera import SimDepthCamera
from sim.scene.shapes import Ellipsoid, Scene, Sphere, wall


@pytest.fixture(scope="module")
def mapper() -> CObstacleMapper:
    cfg = small_config(grid=16, width=80)
    geom, cam = geometry_from_config(cfg)
    return CObstacleMapper(build_index(geom, cam), geom, cam, cfg.perception, cfg.camera)


def test_arm_pixels_are_removed_at_random_q(mapper: CObstacleMapper) -> None:
    rng = np.random.default_rng(11)
    sim = SimDepthCamera(small_config().camera, mapper.geom.arm, Scene([wall()]), seed=5)
    for _ in range(20):
        q = rng.uniform(-1, 1, 3)
        depth = sim.render_metres(q).astype(np.float32)  # with noise and dropouts
        near, _ = render_arm(mapper.cam, mapper.geom.arm, q)
        arm_px = np.isfinite(near)
        om = mapper.obstacle_map(depth, q)
        assert arm_px.sum() > 10
        assert not (np.isfinite(om.seen) & (om.seen > 0) & arm_px).any(), "an arm pixel survived the self-filter"
        snap = mapper.update(depth, q)
        idx = tuple(int(np.argmin(np.abs(a - v))) for a, v in zip(mapper.geom.axes, q, strict=True))
        assert not snap.occupied[idx], "the arm's own configuration is marked as an obstacle"
        assert snap.min_distance_m is not None and snap.min_distance_m > 0.3  # the wall is 0.6 m behind


def test_obstacle_in_front_of_the_arm_is_kept(mapper: CObstacleMapper) -> None:
    q = np.array([0.0, 0.0, 0.0])
    sim = SimDepthCamera(small_config().camera, mapper.geom.arm, Scene([wall(), Sphere((0.0, 0.45, 0.12), 0.05)]))
    om = mapper.obstacle_map(sim.render_metres(q, noise=False).astype(np.float32), q)
    near, _ = render_arm(mapper.cam, mapper.geom.arm, q)
    kept = np.isfinite(near) & np.isfinite(om.seen) & (om.seen > 0)
    assert kept.sum() >= 4
    snap = mapper.update(sim.render_metres(q, noise=False).astype(np.float32), q)
    # true gap 0.05 m; the camera sees only the sphere's front (0.15 m in front of the arm at its centre)
    assert snap.min_distance_m is not None and 0.05 - 0.01 <= snap.min_distance_m < 0.15


# ---------------------------------------------------------------- a moving arm seen obliquely (q's uncertainty)

def _oblique(lag_ms: float | None = None, width: int = 80) -> CObstacleMapper:
    """The mapper of the oblique second view; ``lag_ms`` None = the configured default."""
    cfg = small_config(grid=16, width=width) if lag_ms is None else small_config(grid=16, width=width,
                                                                                 self_filter_lag_ms=lag_ms)
    cfg = replace(cfg, camera=replace(cfg.camera, position_m=(0.7, 0.2, 1.45), look_at_m=(0.0, 0.35, 0.0)))
    geom, cam = geometry_from_config(cfg)
    return CObstacleMapper(build_index(geom, cam), geom, cam, cfg.perception, cfg.camera)


def _moving(m: CObstacleMapper, sim: SimDepthCamera, q: np.ndarray, qd: np.ndarray, lag_s: float):
    """Map one frame of an arm moving at qd whose q estimate lags the real arm by ``lag_s``; the frame
    before it (1/30 s earlier) gives the mapper its qdot."""
    m.reset_tracks()
    m.map_frame(sim.render_metres(q - qd / 30).astype(np.float32), q - qd / 30, stamp=1.0)
    depth = sim.render_metres(q + qd * lag_s).astype(np.float32)
    return depth, m.update(depth, q, stamp=1.0 + 1 / 30)


def _cell(m: CObstacleMapper, q: np.ndarray) -> tuple[int, ...]:
    return tuple(int(np.argmin(np.abs(a - v))) for a, v in zip(m.geom.axes, q, strict=True))


def test_pose_reach_bounds_how_far_the_links_move() -> None:
    arm = _oblique(0.0).geom.arm
    rng = np.random.default_rng(4)
    for _ in range(50):
        q, dq = rng.uniform(-1, 1, 3), rng.uniform(0, 0.05, 3)
        reach = pose_reach_m(arm, dq)
        for s in rng.choice([-1.0, 1.0], size=(8, 3)):
            moved = np.abs(arm_segments(arm, q + s * dq) - arm_segments(arm, q))
            for link in range(3):
                assert np.linalg.norm(moved[link], axis=1).max() <= reach[link] + 1e-9


def test_a_moving_arm_seen_obliquely_leaves_no_ghost_obstacle() -> None:
    """The arm drawn at a q estimate 12 ms behind an arm moving at up to 3 rad/s: obliquely, the real arm's
    edge is seen up to ~2 cm in front of the drawn one. Without the allowance it is kept as an obstacle
    touching the arm (thousands of cells right at q); with it, nothing is."""
    exact, slack = _oblique(0.0), _oblique()
    assert slack.self_lag > 0
    sim = SimDepthCamera(replace(small_config(width=80).camera, position_m=(0.7, 0.2, 1.45),
                                 look_at_m=(0.0, 0.35, 0.0)), exact.geom.arm, Scene([]), seed=2)
    rng = np.random.default_rng(3)
    ghosts = 0
    for _ in range(12):
        q, qd = rng.uniform(-0.8, 0.8, 3), rng.uniform(-3, 3, 3)
        state = sim.rng.bit_generator.state
        _d, s0 = _moving(exact, sim, q, qd, 0.012)
        ghosts += int(s0.stats["seen_cells"])
        sim.rng.bit_generator.state = state  # the same noise for both
        _d, s1 = _moving(slack, sim, q, qd, 0.012)
        assert s1.stats["seen_cells"] == 0, "the moving arm's own edge was kept as an obstacle"
    assert ghosts > 1000, "the scene no longer shows the ghost it is meant to test"


@pytest.mark.parametrize("gap", [0.01, 0.02, 0.03])
def test_a_hand_just_in_front_of_a_moving_link_stays(gap: float) -> None:
    """A flat hand (palm 9 x 9 x 1.2 cm) 1-3 cm in front of link 2, between it and the camera, the arm moving
    at ~1 rad/s with its estimate 8 ms behind: no pixel whose point is beyond the allowance from the drawn arm
    is removed, most of the hand is kept, and q itself stays occupied."""
    m = _oblique(width=160)
    lag = m.self_lag
    camcfg = replace(small_config(width=160).camera, position_m=(0.7, 0.2, 1.45), look_at_m=(0.0, 0.35, 0.0))
    q, qd = np.array([0.3, -0.4, 0.5]), np.array([1.0, -0.8, 0.6])
    segs = arm_segments(m.geom.arm, q)
    mid = segs[1].mean(axis=0)
    half = 0.006
    centre = mid + np.array([0.0, 0.0, m.geom.arm.widths[1] / 2 + gap + half])  # above the link (the camera side)
    palm = Ellipsoid(tuple(centre), (0.045, 0.045, half))
    sim = SimDepthCamera(camcfg, m.geom.arm, Scene([palm]), seed=6)
    depth, snap = _moving(m, sim, q, qd, 0.008)
    bare = SimDepthCamera(camcfg, m.geom.arm, Scene([]), seed=6).render_metres(q + qd * 0.008, noise=False)
    clean = sim.render_metres(q + qd * 0.008, noise=False)
    near, _ = render_arm(m.cam, m.geom.arm, q)
    hand_px = (clean > 0) & ((bare <= 0) | (clean < bare - 0.005)) & (depth > 0)
    over = hand_px & np.isfinite(near)  # the part of the hand drawn over the arm: what the self-filter judges
    assert over.sum() >= 15
    m.reset_tracks()  # the mapper's own estimate from the two frames: |qdot| x the lag
    m.pose_uncertainty(q - qd / 30, 1.0)
    dq = m.pose_uncertainty(q, 1.0 + 1 / 30)
    assert dq is not None and np.allclose(dq, np.abs(qd) * lag)
    om = m.obstacle_map(depth, q, dq)
    kept = np.isfinite(om.seen) & (om.seen > 0)
    reach = np.minimum(pose_reach_m(m.geom.arm, dq), m.self_pad)
    assert reach.max() > 0.004
    pts = m.cam.back_project(depth)
    beyond = np.zeros_like(hand_px)
    beyond[hand_px] = ~within_reach(pts[hand_px], segs, m.geom.arm.widths / 2, reach, m.self_tol)
    assert (beyond & over).any()
    assert not (beyond & ~kept).any(), "an obstacle pixel beyond the pose allowance was removed as the arm"
    assert (hand_px & kept).sum() >= 0.8 * hand_px.sum()
    assert snap.occupied[_cell(m, q)] and not snap.occluded[_cell(m, q)], "the hand no longer occupies q"
