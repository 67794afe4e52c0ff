"""Conservative by construction (issue 12): each way a real obstacle used to vanish from the C-obstacle,
rebuilt with this test's own scenes and checked against exact capsule-sphere distances.

Exactness check: a cell must be occupied when *any* of 27 configurations sampled over the cell (corners,
edge and face centres, centre) brings a link within eps of a sphere -- not only its centre.
"""

from __future__ import annotations

import numpy as np
import pytest
from perception_helpers import small_config

from controller.config import Config
from controller.perception.arm_depth import arm_segments, cell_extent_m, render_arm
from controller.perception.mapper import CObstacleMapper
from controller.perception.precompute import build_index, geometry_from_config
from sim.scene.camera import SimDepthCamera
from sim.scene.shapes import Scene, Sphere, wall

Spheres = list[tuple[tuple[float, float, float], float]]


def _cfg(**per: float | str) -> Config:
    return small_config(grid=16, width=160, cache_dir="/tmp/softarm-test-unused", **per)


@pytest.fixture(scope="module")
def mapper() -> CObstacleMapper:
    cfg = _cfg()
    geom, cam = geometry_from_config(cfg)
    return CObstacleMapper(build_index(geom, cam), geom, cam, cfg.perception, cfg.camera)


def _ignore(m: CObstacleMapper) -> CObstacleMapper:
    cfg = _cfg(grey_policy="ignore")
    return CObstacleMapper(m.index, m.geom, m.cam, cfg.perception, cfg.camera)


def _link_dist(m: CObstacleMapper, qs: np.ndarray, spheres: Spheres) -> np.ndarray:
    """(M,) smallest capsule-surface to sphere-surface distance over links and spheres for configs qs."""
    arm = m.geom.arm
    th = np.cumsum(qs, axis=1)
    steps = arm.lengths[None, :, None] * np.stack([-np.sin(th), np.cos(th)], axis=-1)
    pts = np.concatenate([np.broadcast_to(arm.base, (len(qs), 1, 2)), arm.base + np.cumsum(steps, axis=1)], axis=1)
    a = np.concatenate([pts[:, :-1], np.zeros((len(qs), arm.n, 1))], axis=2)
    b = np.concatenate([pts[:, 1:], np.zeros((len(qs), arm.n, 1))], axis=2)
    best = np.full(len(qs), np.inf)
    for c, r in spheres:
        cc = np.asarray(c)
        w = b - a
        s = np.clip(np.einsum("mlk,mlk->ml", cc - a, w) / np.einsum("mlk,mlk->ml", w, w), 0, 1)
        d = np.linalg.norm(cc - (a + s[..., None] * w), axis=2) - arm.widths[None, :] / 2 - r
        best = np.minimum(best, d.min(axis=1))
    return best


def _must_occupy(m: CObstacleMapper, spheres: Spheres, margin: float) -> np.ndarray:
    """Cells with a sampled configuration within ``margin`` of a sphere (27 samples per cell)."""
    axes = m.geom.axes
    h = [0.5 * float(a[1] - a[0]) for a in axes]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    hit = np.zeros(len(centres), dtype=bool)
    for o in np.stack(np.meshgrid(*([np.array([-1.0, 0.0, 1.0])] * 3), indexing="ij"), axis=-1).reshape(-1, 3):
        hit |= _link_dist(m, centres + o * np.asarray(h), spheres) <= margin
    return hit.reshape(m.shape)


def _depth(m: CObstacleMapper, spheres: Spheres, q: np.ndarray | None, *, noise: bool = False,
           wall_z: float = -0.6) -> np.ndarray:
    sim = SimDepthCamera(_cfg().camera, m.geom.arm, Scene([wall(wall_z), *(Sphere(c, r) for c, r in spheres)]), seed=3)
    return sim.render_metres(q, noise=noise).astype(np.float32)


def _beside_link3(m: CObstacleMapper, q: np.ndarray, gap: float, r: float, out_of_plane: float = 0.0
                  ) -> tuple[float, float, float]:
    """A sphere centre ``gap`` from link 3's surface, beside its middle in the arm plane (or toward the camera)."""
    seg = arm_segments(m.geom.arm, q)[2]
    mid = 0.5 * (seg[0] + seg[1])
    along = (seg[1] - seg[0]) / np.linalg.norm(seg[1] - seg[0])
    side = np.array([-along[1], along[0], 0.0]) if out_of_plane == 0.0 else np.array([0.0, 0.0, 1.0])
    c = mid + side * (m.geom.arm.widths[2] / 2 + gap + r)
    return float(c[0]), float(c[1]), float(c[2])


def test_cell_extent_bound_holds_for_sampled_cell_corners(mapper: CObstacleMapper) -> None:
    """No point of a link moves further than cell_extent_m[l] between a cell's centre and any corner."""
    ext = cell_extent_m(mapper.geom.arm, mapper.geom.axes)
    assert np.all(np.diff(ext) > 0)
    rng = np.random.default_rng(0)
    h = np.array([0.5 * float(a[1] - a[0]) for a in mapper.geom.axes])
    for _ in range(200):
        q = rng.uniform(-1, 1, 3)
        dq = rng.choice([-1.0, 1.0], 3) * h
        p0, p1 = mapper.geom.arm.joint_positions(q), mapper.geom.arm.joint_positions(q + dq)
        moved = np.linalg.norm(p1 - p0, axis=1)[1:]
        assert np.all(moved <= ext + 1e-12)


def test_palm_beside_the_arm_is_not_self_filtered(mapper: CObstacleMapper) -> None:
    """A palm 12 mm beside link 3 (inside the 2 cm pad): none of its pixels is erased as arm, and every cell
    whose sampled configurations come within eps of it is occupied."""
    q = np.array([0.2, -0.3, 0.4])
    palm: Spheres = [(_beside_link3(mapper, q, 0.012, 0.04), 0.04)]
    depth = _depth(mapper, palm, q)
    scene_only = _depth(mapper, palm, None)
    near, _ = render_arm(mapper.cam, mapper.geom.arm, q)
    palm_px = (scene_only < 2.0) & ~np.isfinite(near)  # palm pixels the arm does not hide
    assert palm_px.sum() > 20
    om = mapper.obstacle_map(depth, q)
    assert om.arm is not None and not (om.arm & palm_px).any(), "palm pixels erased as arm"
    snap = _ignore(mapper).update(depth, q)  # seen cells alone must cover it
    missed = _must_occupy(mapper, palm, mapper.eps) & ~snap.occupied
    assert not missed.any(), f"{missed.sum()} cells within eps of the palm are free"


def test_palm_touching_the_arm_keeps_its_pixels(mapper: CObstacleMapper) -> None:
    q = np.array([-0.3, 0.5, 0.2])
    palm: Spheres = [(_beside_link3(mapper, q, 0.0, 0.04), 0.04)]
    depth = _depth(mapper, palm, q)
    near, _ = render_arm(mapper.cam, mapper.geom.arm, q)
    palm_px = (_depth(mapper, palm, None) < 2.0) & ~np.isfinite(near)
    om = mapper.obstacle_map(depth, q)
    assert om.arm is not None and not (om.arm & palm_px).any()
    snap = _ignore(mapper).update(depth, q)
    idx = tuple(int(np.argmin(np.abs(a - v))) for a, v in zip(mapper.geom.axes, q, strict=True))
    assert snap.occupied[idx], "the arm touches the palm: its own cell must be occupied"
    assert not (_must_occupy(mapper, palm, mapper.eps) & ~snap.occupied).any()


def test_fingertip_just_in_front_of_a_link_is_kept(mapper: CObstacleMapper) -> None:
    """A 16 mm fingertip 6 mm in front of link 3 (between camera and link)."""
    q = np.array([0.1, 0.2, -0.3])
    tip: Spheres = [(_beside_link3(mapper, q, 0.006, 0.008, out_of_plane=1.0), 0.008)]
    for noise in (False, True):
        depth = _depth(mapper, tip, q, noise=noise)
        snap = _ignore(mapper).update(depth, q)
        idx = tuple(int(np.argmin(np.abs(a - v))) for a, v in zip(mapper.geom.axes, q, strict=True))
        assert snap.stats["obstacle_pixels"] > 0
        assert snap.occupied[idx], f"noise={noise}: fingertip erased, the arm's own cell is free"


def test_arm_alone_is_not_an_obstacle_under_noise(mapper: CObstacleMapper) -> None:
    """The price side: with the tight tolerances the arm itself still never occupies its own cell."""
    rng = np.random.default_rng(4)
    sim = SimDepthCamera(_cfg().camera, mapper.geom.arm, Scene([wall()]), seed=8)
    for _ in range(30):
        q = rng.uniform(-1, 1, 3)
        snap = mapper.update(sim.render_metres(q).astype(np.float32), q)
        idx = tuple(int(np.argmin(np.abs(a - v))) for a, v in zip(mapper.geom.axes, q, strict=True))
        assert not snap.occupied[idx]
        assert snap.stats["obstacle_pixels"] > 0.9 * (snap.stats["obstacle_pixels"] + 0)  # wall seen


def test_dark_object_is_unknown_not_background(mapper: CObstacleMapper) -> None:
    """A sphere that returns nothing (all its pixels invalid), the wall 0.5 m behind it: its pixels are
    unknown (never the wall's depth), and every cell where the arm meets it is occupied by default."""
    dark: Spheres = [((0.25, 0.45, 0.0), 0.06)]
    depth = _depth(mapper, [], None, wall_z=-0.56)
    obj = _depth(mapper, dark, None, wall_z=-0.56) < 1.58
    depth[obj] = 0.0
    om = mapper.obstacle_map(depth, None)
    assert np.all(om.seen[obj] == 0.0), "dark pixels filled from the background"
    snap = mapper.update(depth, None)
    must = _must_occupy(mapper, dark, 0.0)
    assert must.any() and not (must & ~snap.occupied).any()
    grey_only = _ignore(mapper).update(depth, None)
    assert grey_only.occluded is not None and not (must & ~(grey_only.occupied | grey_only.occluded)).any()


def test_isolated_dropouts_are_filled_from_the_nearest_neighbour(mapper: CObstacleMapper) -> None:
    depth = _depth(mapper, [((0.2, 0.4, 0.0), 0.05)], None)
    rng = np.random.default_rng(1)
    holes = rng.random(depth.shape) < 0.01
    depth[holes] = 0.0
    om = mapper.obstacle_map(depth, None)
    assert om.unknown_pixels < holes.sum() * 0.2


def test_unknown_band_never_downgrades_a_seen_sphere(mapper: CObstacleMapper) -> None:
    """A clearly seen sphere with an 8 px invalid band around it: cells where the arm intersects the sphere
    stay occupied from the seen pixels (grey policy off), not grey."""
    ball: Spheres = [((0.3, 0.35, 0.0), 0.06)]
    depth = _depth(mapper, ball, None)
    u0, v0, _ = mapper.cam.project(np.array([0.3 - 0.06, 0.35 + 0.06, 0.06]))
    u1, v1, _ = mapper.cam.project(np.array([0.3 + 0.06, 0.35 - 0.06, 0.06]))
    u0, v0, u1, v1 = int(u0) - 1, int(v0) - 1, int(u1) + 2, int(v1) + 2
    frame = np.zeros(depth.shape, dtype=bool)
    frame[v0 - 8:v1 + 8, u0 - 8:u1 + 8] = True
    frame[v0:v1, u0:u1] = False
    depth[frame] = 0.0  # an 8 px invalid band all around the sphere
    assert np.isfinite(depth[v0:v1, u0:u1]).all() and (depth[v0:v1, u0:u1] < 1.6).any()
    snap = _ignore(mapper).update(depth, None)
    must = _must_occupy(mapper, ball, 0.0)
    assert must.any() and not (must & ~snap.occupied).any(), f"{(must & ~snap.occupied).sum()} only grey"


def test_thick_obstacle_counts_through_the_grey_policy(mapper: CObstacleMapper) -> None:
    """A 52 cm deep body (deeper than obstacle_depth_m): cells deep inside it are grey; by default they act."""
    body: Spheres = [((0.1, 0.3, 0.2), 0.26)]  # front 46 cm in front of the arm plane, back 6 cm behind
    depth = _depth(mapper, body, None)
    must = _must_occupy(mapper, body, 0.0)
    plain = _ignore(mapper).update(depth, None)
    assert plain.occluded is not None and (must & ~plain.occupied).any()  # the gap the policy closes
    snap = mapper.update(depth, None)
    assert not (must & ~snap.occupied).any()


def test_no_cell_near_random_spheres_is_free_over_its_whole_extent(mapper: CObstacleMapper) -> None:
    """Discretisation: samples over each cell, not only its centre, within eps of a seen sphere."""
    rng = np.random.default_rng(17)
    for _ in range(3):
        balls: Spheres = []
        for _ in range(2):
            c = (float(rng.uniform(-0.5, 0.5)), float(rng.uniform(0.1, 0.7)), float(rng.uniform(-0.02, 0.05)))
            balls.append((c, float(rng.uniform(0.03, 0.08))))
        snap = _ignore(mapper).update(_depth(mapper, balls, None), None)
        missed = _must_occupy(mapper, balls, mapper.eps) & ~snap.occupied
        assert not missed.any(), f"{missed.sum()} cells free whose samples are within eps"


def test_config_grey_policy_is_validated() -> None:
    from controller.config import ConfigError
    from controller.config.load import config_from_dict

    assert config_from_dict({}).perception.grey_policy == "occupied"
    assert config_from_dict({"perception": {"grey_policy": "ignore"}}).perception.grey_policy == "ignore"
    with pytest.raises(ConfigError):
        config_from_dict({"perception": {"grey_policy": "sometimes"}})
