"""Self-filtering: the arm's own pixels disappear at any q, an obstacle in front of the arm stays."""

from __future__ import annotations

import numpy as np
import pytest
from perception_helpers import small_config

from controller.perception.arm_depth import render_arm
from controller.perception.mapper import CObstacleMapper
from controller.perception.precompute import build_index, geometry_from_config
from sim.scene.camera import SimDepthCamera
from sim.scene.shapes import Scene, Sphere, wall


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
