"""The fast C-obstacle update equals dense eq. 2, and misses no collision that exact geometry finds."""

from __future__ import annotations

import numpy as np
import pytest
from perception_helpers import small_config

from controller.control.arm_model import ArmModel
from controller.perception.mapper import CObstacleMapper
from controller.perception.precompute import build_index, geometry_from_config
from controller.perception.reference import bruteforce
from sim.scene.camera import SimDepthCamera
from sim.scene.shapes import Scene, Sphere, preset, room, wall


@pytest.fixture(scope="module")
def mapper() -> CObstacleMapper:
    cfg = small_config(grid=16, width=80)
    geom, cam = geometry_from_config(cfg)
    return CObstacleMapper(build_index(geom, cam), geom, cam, cfg.perception, cfg.camera)


def _random_scene(rng: np.random.Generator) -> Scene:
    shapes = [*room()] if rng.random() < 0.5 else []
    for _ in range(rng.integers(1, 5)):
        c = (float(rng.uniform(-0.6, 0.6)), float(rng.uniform(-0.1, 0.8)), float(rng.uniform(-0.1, 0.5)))
        shapes.append(Sphere(c, float(rng.uniform(0.03, 0.15))))
    return Scene(shapes)


def test_fast_update_equals_dense_eq2_cell_for_cell(mapper: CObstacleMapper) -> None:
    rng = np.random.default_rng(7)
    sim = SimDepthCamera(small_config().camera, mapper.geom.arm, Scene())
    for trial in range(6):
        sim.scene = _random_scene(rng)
        q = rng.uniform(-1, 1, 3)
        depth = sim.render_metres(q if trial % 2 else None, 0.0, noise=True).astype(np.float32)
        if trial == 5:  # a block of unknown pixels (a large dropout)
            depth[10:30, 20:50] = 0
        om = mapper.obstacle_map(depth, q)
        snap = mapper.update(depth, q)
        occ, occl = bruteforce(mapper, om)
        occ = occ | occl  # the default grey policy: grey cells count for the C-Force
        assert np.array_equal(snap.occupied, occ), f"trial {trial}: occupied differs in {np.sum(snap.occupied ^ occ)}"
        assert snap.occluded is not None
        assert np.array_equal(snap.occluded, occl), f"trial {trial}: occluded differs"


def test_combine_of_marked_links_only_equals_every_link_and_counts_match_cells(mapper: CObstacleMapper) -> None:
    """The per-link marks combined over only the links that have marks are the same cells as over all of them
    (empty links are skipped, not lost), a new array each time; the snapshot's counts are its cells'."""
    rng = np.random.default_rng(3)
    g = mapper.geom.grid
    for marked in ([], [0], [2], [1, 2], [0, 1, 2]):
        per_link = tuple(np.zeros(g ** (k + 1), np.uint8) for k in range(3))
        for k in marked:
            per_link[k][rng.choice(g ** (k + 1), size=max(1, g ** (k + 1) // 100), replace=False)] = 1
        before = [p.copy() for p in per_link]
        full = np.zeros(mapper.shape, bool)
        for idx in np.ndindex(*mapper.shape):
            full[idx] = any(per_link[k][np.ravel_multi_index(idx[:k + 1], (g,) * (k + 1))] for k in range(3))
        a = mapper.combine(per_link, marked)
        assert np.array_equal(a, full) and np.array_equal(mapper.combine(per_link), full)
        a[...] = True  # the caller owns the result: the marks are untouched
        assert all(np.array_equal(p, b) for p, b in zip(per_link, before, strict=True))
        grey = mapper.grey_cells(per_link)
        assert mapper.uncovered is None
        assert (grey is None) == (not marked)
        assert grey is None or np.array_equal(grey, full)
    sim = SimDepthCamera(small_config().camera, mapper.geom.arm, preset("between"))
    for q in (None, np.array([0.3, -0.4, 0.5])):
        snap = mapper.update(sim.render_metres(q, noise=False).astype(np.float32), q)
        assert snap.occluded is not None
        assert snap.stats["occupied_cells"] == np.count_nonzero(snap.occupied)
        assert snap.stats["occluded_cells"] == np.count_nonzero(snap.occluded)
        assert snap.stats["seen_cells"] == np.count_nonzero(snap.occupied & ~snap.occluded)


def test_between_scene_is_occluded_and_counts_by_default(mapper: CObstacleMapper) -> None:
    """A person between camera and arm hides the workspace: grey, and (grey policy 'occupied') acted on."""
    sim = SimDepthCamera(small_config().camera, mapper.geom.arm, preset("between"))
    depth = sim.render_metres(None, noise=False).astype(np.float32)
    snap = mapper.update(depth)
    assert snap.occluded is not None
    assert snap.occluded.mean() > 0.9
    assert snap.stats["seen_cells"] < 0.1 * snap.occupied.size
    assert snap.occupied.mean() > 0.9
    ignore = CObstacleMapper(mapper.index, mapper.geom, mapper.cam,
                             small_config(grid=16, width=80, grey_policy="ignore").perception, small_config().camera)
    assert ignore.update(depth).occupied.mean() < 0.1


def _capsule_sphere_distance(seg: np.ndarray, r_link: float, c: np.ndarray, r: float) -> float:
    a, b = seg
    w = b - a
    s = np.clip(np.dot(c - a, w) / np.dot(w, w), 0.0, 1.0)
    return float(np.linalg.norm(c - (a + s * w)) - r_link - r)


def test_no_missed_collision_cells_against_exact_geometry(mapper: CObstacleMapper) -> None:
    """Spheres the camera sees (wall behind, no arm in the image): every cell within eps of one is occupied."""
    rng = np.random.default_rng(3)
    arm: ArmModel = mapper.geom.arm
    sim = SimDepthCamera(small_config().camera, arm, Scene())
    axes = mapper.geom.axes
    qs = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    segs = np.stack([np.array([[*p0, 0.0], [*p1, 0.0]]) for q in qs
                     for p0, p1 in zip(arm.joint_positions(q)[:-1], arm.joint_positions(q)[1:], strict=True)])
    segs = segs.reshape(len(qs), 3, 2, 3)
    false_pos, truly = 0, 0
    for _ in range(5):
        c = np.array([rng.uniform(-0.5, 0.5), rng.uniform(0.1, 0.7), rng.uniform(-0.02, 0.06)])
        r = float(rng.uniform(0.03, 0.1))
        sim.scene = Scene([wall(-1.0), Sphere(tuple(c), r)])
        snap = mapper.update(sim.render_metres(None, noise=False).astype(np.float32))
        exact = np.array([min(_capsule_sphere_distance(segs[i, k], arm.widths[k] / 2, c, r) for k in range(3))
                          <= mapper.eps for i in range(len(qs))]).reshape(snap.occupied.shape)
        missed = exact & ~snap.occupied
        assert not missed.any(), f"{missed.sum()} collision cells missed for sphere {c}, r={r:.3f}"
        truly += int(exact.sum())
        false_pos += int((snap.occupied & ~exact).sum())
    rate = false_pos / max(false_pos + truly, 1)
    print(f"\nexact-geometry check: {truly} colliding cells, {false_pos} false positives "
          f"({100 * rate:.1f} % of occupied cells)")
    assert truly > 0


def test_oblique_camera_fast_update_equals_dense_eq2() -> None:
    from dataclasses import replace

    cfg = small_config(grid=12, width=64)
    cfg = replace(cfg, camera=replace(cfg.camera, position_m=(0.9, 0.8, 1.3), look_at_m=(0.0, 0.3, 0.0)))
    geom, cam = geometry_from_config(cfg)
    mapper = CObstacleMapper(build_index(geom, cam), geom, cam, cfg.perception, cfg.camera)
    sim = SimDepthCamera(cfg.camera, geom.arm, Scene())
    rng = np.random.default_rng(21)
    for _ in range(3):
        sim.scene = _random_scene(rng)
        q = rng.uniform(-1, 1, 3)
        depth = sim.render_metres(q).astype(np.float32)
        snap = mapper.update(depth, q)
        occ, occl = bruteforce(mapper, mapper.obstacle_map(depth, q))
        assert np.array_equal(snap.occupied, occ | occl)
        assert snap.occluded is not None and np.array_equal(snap.occluded, occl)


def test_numpy_marker_equals_compiled_scan(mapper: CObstacleMapper) -> None:
    from controller.perception.reference import NumpyMarker

    nm = NumpyMarker(mapper)
    rng = np.random.default_rng(9)
    sim = SimDepthCamera(small_config().camera, mapper.geom.arm, Scene())
    for name in ("beside", "between", "hand", None, None):
        sim.scene = preset(name) if name else _random_scene(rng)
        q = rng.uniform(-1, 1, 3)
        depth = sim.render_metres(q).astype(np.float32)
        tq, uq = mapper.thresholds(mapper.obstacle_map(depth, q))
        fast = mapper.mark(tq, uq)
        occ, grey = nm.mark(tq, uq)
        o_fast, o_np = mapper.combine(fast.occ), mapper.combine(occ)
        assert np.array_equal(o_fast, o_np)
        assert np.array_equal(mapper.combine(fast.grey) & ~o_fast, mapper.combine(grey) & ~o_np)
