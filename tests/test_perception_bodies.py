"""Static scene, bodies and tracks (issue 12): background storage, static/dynamic split, tracking accuracy
against the simulation's truth, and the defined behaviour for bad input."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from perception_helpers import small_config

from controller.config import Config, ConfigError, config_from_dict
from controller.config.perception import StaticBoxConfig
from controller.perception.arm_depth import arm_segments
from controller.perception.background import (
    Background,
    BackgroundLearner,
    BackgroundProblem,
    background_key,
    load_background,
    load_background_for,
    save_background,
)
from controller.perception.bodies import (
    FIT_BAND_M,
    REFINE_RADIUS_M,
    REFINE_SCALE_M,
    BodyMeasurement,
    PointFilter,
    Tracker,
    approach_speed,
    body_velocity,
    capsule_nearest,
    closing_speed,
    fit_sphere,
    refine_sphere,
)
from controller.perception.bodies_msg import decode_bodies, encode_bodies
from controller.perception.camera_model import PinholeCamera
from controller.perception.cobstacle import BodyTrack, CObstacleSnapshot
from controller.perception.mapper import CObstacleMapper
from controller.perception.precompute import build_index, geometry_from_config
from controller.safety.blind_guard import tracker_says_approaching
from sim.scene.camera import SimDepthCamera
from sim.scene.shapes import Box, Capsule, Scene, Sphere, room


def _cfg(tmp: Path | str = "/tmp/softarm-test-unused", **per: float | str) -> Config:
    return small_config(grid=16, width=160, cache_dir=str(tmp), **per)


@pytest.fixture(scope="module")
def index_geom() -> tuple[object, object, PinholeCamera]:
    cfg = _cfg()
    geom, cam = geometry_from_config(cfg)
    return build_index(geom, cam), geom, cam


def _mapper(index_geom: tuple[object, object, PinholeCamera], cfg: Config) -> CObstacleMapper:
    index, geom, cam = index_geom
    return CObstacleMapper(index, geom, cam, cfg.perception, cfg.camera)  # type: ignore[arg-type]


def _learn(m: CObstacleMapper, scene: Scene, frames: int = 12, seed: int = 0) -> Background:
    sim = SimDepthCamera(_cfg().camera, m.geom.arm, scene, seed=seed)
    learner = BackgroundLearner(m.cam, 0.001, 0.003)
    rng = np.random.default_rng(seed)
    for _ in range(frames):
        q = rng.uniform(-1, 1, 3)
        d = sim.render_metres(q).astype(np.float32)
        learner.add(d, m.arm_mask(d, q))
    return learner.result()


def _true_separation(m: CObstacleMapper, q: np.ndarray, centre: np.ndarray, r: float) -> float:
    d, _, _ = capsule_nearest(centre, arm_segments(m.geom.arm, q), m.geom.arm.widths / 2)
    return d - r


# ---------------------------------------------------------------------------------------------- storage

def test_background_roundtrip_stale_and_corrupt(tmp_path: Path, index_geom: tuple[object, object, PinholeCamera]
                                                ) -> None:
    m = _mapper(index_geom, _cfg())
    bg = _learn(m, Scene(room()), frames=5)
    assert bg.known_fraction > 0.95
    path = tmp_path / "bg.npz"
    save_background(bg, path)
    assert not list(tmp_path.glob("*.tmp*")), "temporary file left behind"
    back = load_background(path, bg.key, bg.depth.shape)
    assert np.array_equal(back.depth, bg.depth) and np.array_equal(back.band, bg.band)
    moved = replace(m.cam, position=m.cam.position + np.array([0.0, 0.01, 0.0]))
    with pytest.raises(BackgroundProblem, match="stale"):
        load_background(path, background_key(moved, 0.001), bg.depth.shape)
    with pytest.raises(BackgroundProblem, match="stale"):
        load_background(path, bg.key, (60, 80))
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    bad = tmp_path / "bad.npz"
    bad.write_bytes(bytes(raw))
    with pytest.raises(BackgroundProblem, match="corrupt"):
        load_background(bad, bg.key, bg.depth.shape)
    with pytest.raises(BackgroundProblem, match="no background"):
        load_background(tmp_path / "none.npz", bg.key, bg.depth.shape)


def test_stale_background_is_refused_and_reported(tmp_path: Path,
                                                  index_geom: tuple[object, object, PinholeCamera]) -> None:
    """A background of another camera pose: refused, reported, and every obstacle is a body."""
    m = _mapper(index_geom, _cfg())
    bg = _learn(m, Scene(room()), frames=5)
    path = tmp_path / "bg.npz"
    save_background(replace(bg, key=background_key(replace(m.cam, position=m.cam.position + 0.05), 0.001)), path)
    cfg = _cfg(tmp_path, background_file=str(path))
    got, problem = load_background_for(m.cam, cfg.perception, cfg.camera)
    assert got is None and problem is not None and "stale" in problem
    m2 = _mapper(index_geom, cfg)
    q = np.array([0.2, 0.3, -0.2])
    snap = m2.update(SimDepthCamera(cfg.camera, m.geom.arm, Scene(room())).render_metres(q).astype(np.float32), q)
    assert "background_refused" in snap.scene_status and "no_background" in snap.scene_status
    assert snap.bodies >= 1 and snap.separation_m is not None and math.isfinite(snap.separation_m)
    # conservative: the table (8 cm below the arm's base) is then the nearest "body"
    assert snap.separation_m == pytest.approx(snap.min_distance_m, abs=1e-6)


# ---------------------------------------------------------------------------------------------- split

def test_no_false_bodies_with_the_arm_moving_through_its_workspace(
        index_geom: tuple[object, object, PinholeCamera]) -> None:
    m = _mapper(index_geom, _cfg())
    assert m.bodies is not None
    m.bodies.set_background(_learn(m, Scene(room()), frames=12, seed=1))
    sim = SimDepthCamera(_cfg().camera, m.geom.arm, Scene(room()), seed=7)
    rng = np.random.default_rng(3)
    q = rng.uniform(-1, 1, 3)
    worst = 0
    for k in range(60):  # 2 s at 30 Hz, a new target every 10 frames
        if k % 10 == 0:
            target = rng.uniform(-1, 1, 3)
        q = q + np.clip(target - q, -0.05, 0.05)
        snap = m.update(sim.render_metres(q).astype(np.float32), q, stamp=k / 30)
        worst = max(worst, snap.bodies)
        assert snap.scene_status == ()
        assert snap.static_distance_m is not None
    assert worst == 0


def test_configured_table_is_static_without_a_learned_background(
        index_geom: tuple[object, object, PinholeCamera]) -> None:
    boxes = (StaticBoxConfig("table", (-1.2, -0.9, -0.5), (1.2, -0.10, 0.5)),
             StaticBoxConfig("wall", (-5.0, -5.0, -0.65), (5.0, 5.0, -0.6)))
    m = _mapper(index_geom, replace(_cfg(), perception=replace(_cfg().perception, static_boxes=boxes)))
    q = np.array([0.1, 0.2, 0.3])
    snap = m.update(SimDepthCamera(_cfg().camera, m.geom.arm, Scene(room()), seed=2).render_metres(q)
                    .astype(np.float32), q)
    assert snap.bodies == 0 and snap.scene_status == () and snap.separation_m == math.inf


def test_hand_touching_the_table_is_a_body(index_geom: tuple[object, object, PinholeCamera]) -> None:
    m = _mapper(index_geom, _cfg())
    assert m.bodies is not None
    m.bodies.set_background(_learn(m, Scene(room()), frames=8))
    q = np.array([0.6, 0.3, 0.2])
    hand = Sphere((0.4, -0.10 + 0.045, 0.2), 0.045)  # resting on the table top
    snap = m.update(SimDepthCamera(_cfg().camera, m.geom.arm, Scene([*room(), hand]), seed=4)
                    .render_metres(q).astype(np.float32), q)
    assert snap.bodies == 1
    truth = _true_separation(m, q, np.asarray(hand.centre), 0.045)
    assert snap.separation_m is not None and abs(snap.separation_m - truth) < 0.02


def test_changed_background_is_reported(index_geom: tuple[object, object, PinholeCamera]) -> None:
    """A fixture that was learned and then taken away: reported after background_change_s, and what shows
    behind it is a body until the background is learned again (never silently furniture)."""
    fixture = Box((0.3, 0.6, -0.3), (0.6, 0.9, -0.1))
    cfg = _cfg(background_change_s=0.2)
    m = _mapper(index_geom, cfg)
    assert m.bodies is not None
    m.bodies.set_background(_learn(m, Scene([*room(), fixture]), frames=8))
    sim = SimDepthCamera(cfg.camera, m.geom.arm, Scene(room()), seed=5)
    q = np.array([-0.5, 0.2, 0.1])
    status: tuple[str, ...] = ()
    for k in range(10):
        snap = m.update(sim.render_metres(q).astype(np.float32), q, stamp=k / 30)
        status = snap.scene_status
    assert "background_changed" in status
    assert snap.bodies >= 1


# ---------------------------------------------------------------------------------------------- tracks

@pytest.mark.parametrize("speed", [0.5, 1.0, 2.0])
def test_separation_and_approach_speed_against_truth(index_geom: tuple[object, object, PinholeCamera],
                                                     speed: float) -> None:
    m = _mapper(index_geom, _cfg())
    assert m.bodies is not None
    m.bodies.set_background(_learn(m, Scene(room()), frames=8))
    q = np.array([0.3, -0.4, 0.5])
    start, direction = np.array([0.75, 0.45, 0.0]), np.array([-1.0, 0.0, 0.0])
    sim = SimDepthCamera(_cfg().camera, m.geom.arm, Scene(room()), seed=6)
    sep_err, appr_err = [], []
    for k in range(10):
        t = k / 30
        c = start + direction * speed * t
        sim.scene = Scene([*room(), Sphere(tuple(c), 0.045)])
        snap = m.update(sim.render_metres(q).astype(np.float32), q, stamp=t)
        truth = _true_separation(m, q, c, 0.045)
        if truth < 0.02:
            break
        assert snap.bodies == 1 and snap.separation_m is not None
        sep_err.append(abs(snap.separation_m - truth))
        _, _, axis_pt = capsule_nearest(c, arm_segments(m.geom.arm, q), m.geom.arm.widths / 2)
        u = (axis_pt - c) / np.linalg.norm(axis_pt - c)
        if k >= 3:
            assert snap.approach_mps is not None
            appr_err.append(abs(snap.approach_mps - float(speed * direction @ u)))
        tr = snap.tracks[0]
        assert tr.id == snap.tracks[0].id and tr.sigma_pos_m > 0 and snap.nearest_link == tr.nearest_link
    assert max(sep_err) <= 0.02, sep_err
    assert appr_err and max(appr_err) <= 0.15, appr_err


def _sums(p: np.ndarray) -> np.ndarray:
    f = np.zeros(14)
    f[:6] = [(p[:, i] * p[:, j]).sum() for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))]
    r2 = (p ** 2).sum(axis=1)
    f[6:9] = (r2[:, None] * p).sum(axis=0)
    f[9], f[10], f[11:14] = r2.sum(), len(p), p.sum(axis=0)
    return f


def test_sphere_fit_sums_give_the_centre_and_refuse_a_flat_patch() -> None:
    rng = np.random.default_rng(3)
    centre, r = np.array([0.1, -0.05, 1.2]), 0.045  # relative to the camera centre, camera looking along +z
    dirs = rng.normal(size=(400, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    dirs = dirs[dirs[:, 2] < -0.3][:60]  # the cap that faces the camera, as it sees it
    pts = centre + r * dirs + rng.normal(scale=0.003, size=(len(dirs), 3))

    got = fit_sphere(_sums(pts), 0.003)
    assert got is not None
    c, rad = got
    assert np.linalg.norm(c - centre) < 0.012 and abs(rad - r) < 0.012, (c, rad)
    flat = np.column_stack([rng.uniform(-0.03, 0.03, 60), rng.uniform(-0.03, 0.03, 60),
                            1.2 + rng.normal(scale=0.003, size=60)])
    assert fit_sphere(_sums(flat), 0.003) is None  # a plane within the noise: no curvature, no centre
    assert fit_sphere(_sums(pts[:8]), 0.003) is None  # too few points


def test_refined_sphere_is_not_pulled_off_the_hand_by_its_forearm() -> None:
    """A hand (sphere r 4.5 cm) 1 m in front of the camera with its forearm (capsule r 4 cm) going sideways: the
    algebraic fit of the points near its front weighs the forearm's in and is 2 cm off; the robust geometric
    refinement from a start 1.8 cm off lands within a few mm, and one started where no points are refuses."""
    cam = PinholeCamera.from_config(_cfg().camera)
    rays = cam.ray_dirs().reshape(-1, 3)
    ray = rays[(cam.height // 2) * cam.width + cam.width // 2]
    ray = ray / np.linalg.norm(ray)
    c = cam.position + 1.0 * ray
    d = Scene([Sphere(tuple(c), 0.045), Capsule(tuple(c), tuple(c + np.array([0.0, 0.25, 0.0])), 0.04)]).depth(cam)
    d = d.astype(np.float32).reshape(-1)
    noise = np.random.default_rng(5).normal(scale=0.003, size=d.shape)
    d = np.where(np.isfinite(d), d + noise, 0.0).astype(np.float32)
    labels = (d > 0).astype(np.int32)
    pts = cam.position + rays * d[:, None]
    on = np.flatnonzero(labels)
    pix = int(on[np.argmin(((pts[on] - (c - 0.045 * ray)) ** 2).sum(axis=1))])  # its front, facing the camera
    near = pts[on[((pts[on] - pts[pix]) ** 2).sum(axis=1) <= REFINE_RADIUS_M ** 2]]
    alg = fit_sphere(_sums(near - cam.position), 0.003)
    assert alg is not None and np.linalg.norm(cam.position + alg[0] - c) > 0.015, alg
    win = np.array([0, cam.height, 0, cam.width], dtype=np.int64)
    out = np.empty(6)
    refine_sphere(labels, 1, cam.width, win, d, rays, cam.position, pts[pix], REFINE_RADIUS_M,
                  c + np.array([0.012, -0.008, 0.01]), 0.04, REFINE_SCALE_M, 8, out)
    assert np.linalg.norm(out[:3] - c) < 0.006 and abs(out[3] - 0.045) < 0.005, out
    assert out[4] < out[5]  # the forearm's points got no weight
    refine_sphere(labels, 1, cam.width, win, d, rays, cam.position, pts[pix], REFINE_RADIUS_M,
                  c + 0.2 * ray, 0.04, REFINE_SCALE_M, 8, out)
    assert out[4] < 12  # no sphere there: too few points with weight, the caller keeps the algebraic fit


def test_direction_comes_from_the_hands_centre_not_its_rim(index_geom: tuple[object, object, PinholeCamera]
                                                           ) -> None:
    """A hand a few cm from a link, the side nearest the link hidden from the camera: the fitted centre of
    its leading part is near the true centre, so the approach direction is too (the rim point's was not)."""
    m = _mapper(index_geom, _cfg())
    assert m.bodies is not None
    m.bodies.set_background(_learn(m, Scene(room()), frames=8))
    q = np.array([0.3, -0.4, 0.5])
    segs = arm_segments(m.geom.arm, q)
    mid = 0.5 * (segs[1, 0] + segs[1, 1])
    axis = (segs[1, 1] - segs[1, 0]) / np.linalg.norm(segs[1, 1] - segs[1, 0])
    side = np.cross(axis, [0.0, 0.0, 1.0])
    sim = SimDepthCamera(_cfg().camera, m.geom.arm, Scene(room()), seed=4)
    errs = []
    for k, gap in enumerate((0.12, 0.10, 0.08, 0.06, 0.05)):
        c = mid + side * (gap + 0.045 + m.geom.arm.widths[1] / 2)
        sim.scene = Scene([*room(), Sphere(tuple(c), 0.045)])
        m.update(sim.render_metres(q).astype(np.float32), q, stamp=k / 30)
        tr = m.bodies.tracker.tracks
        assert len(tr) == 1
        if tr[0].centre_off is not None:
            errs.append(float(np.linalg.norm(tr[0].pos + tr[0].centre_off - c)))
    assert len(errs) >= 3, errs  # the fit is found on most frames
    assert max(errs) < 0.02, errs
    assert FIT_BAND_M > 0.03


def test_track_keeps_its_id_and_coasts_briefly(index_geom: tuple[object, object, PinholeCamera]) -> None:
    m = _mapper(index_geom, _cfg(track_max_missed=2))
    assert m.bodies is not None
    m.bodies.set_background(_learn(m, Scene(room()), frames=6))
    q = np.array([-0.6, 0.0, 0.0])
    sim = SimDepthCamera(_cfg().camera, m.geom.arm, Scene(room()), seed=9)
    ids = set()
    for k in range(6):
        sim.scene = Scene([*room(), Sphere((0.6 - 0.02 * k, 0.5, 0.0), 0.05)])
        ids |= {t.id for t in m.update(sim.render_metres(q).astype(np.float32), q, stamp=k / 30).tracks}
    assert len(ids) == 1
    sim.scene = Scene(room())
    gone = [m.update(sim.render_metres(q).astype(np.float32), q, stamp=(6 + k) / 30) for k in range(4)]
    assert gone[0].bodies == 1 and gone[0].tracks[0].missed == 1  # coasting, still counted
    assert gone[-1].bodies == 0 and gone[-1].separation_m == math.inf


# ---------------------------------------------------------------------------------------------- bad input

def test_wrong_frame_size_is_refused(index_geom: tuple[object, object, PinholeCamera]) -> None:
    m = _mapper(index_geom, _cfg())
    with pytest.raises(ValueError, match="depth frame is"):
        m.update(np.ones((60, 80), np.float32), np.zeros(3))


def test_no_arm_state_means_unknown(index_geom: tuple[object, object, PinholeCamera]) -> None:
    m = _mapper(index_geom, _cfg())
    snap = m.update(SimDepthCamera(_cfg().camera, m.geom.arm, Scene(room())).render_metres(None).astype(np.float32))
    assert snap.separation_m is None and "no_arm_state" in snap.scene_status


def test_body_inside_the_self_filter_pad_stays_a_body(index_geom: tuple[object, object, PinholeCamera]) -> None:
    """A hand reaching into the pad around link 2 (touching it): its pixels stay, it is a body at ~0 m."""
    m = _mapper(index_geom, _cfg())
    assert m.bodies is not None
    m.bodies.set_background(_learn(m, Scene(room()), frames=6))
    q = np.array([0.0, 0.5, 0.0])
    seg = arm_segments(m.geom.arm, q)[1]
    mid = 0.5 * (seg[0] + seg[1])
    along = (seg[1] - seg[0]) / np.linalg.norm(seg[1] - seg[0])
    side = np.array([-along[1], along[0], 0.0])
    c = mid + side * (0.02 + 0.005 + 0.045)
    snap = m.update(SimDepthCamera(_cfg().camera, m.geom.arm, Scene([*room(), Sphere(tuple(c), 0.045)]), seed=3)
                    .render_metres(q).astype(np.float32), q)
    assert snap.bodies == 1 and snap.separation_m is not None and snap.separation_m < 0.02
    assert snap.nearest_link == 1


def test_bodies_payload_is_strict_versioned_json(index_geom: tuple[object, object, PinholeCamera]) -> None:
    m = _mapper(index_geom, _cfg())
    q = np.array([0.2, 0.1, 0.0])
    snap = m.update(SimDepthCamera(_cfg().camera, m.geom.arm, Scene([*room(), Sphere((0.5, 0.5, 0.0), 0.05)]))
                    .render_metres(q).astype(np.float32), q, stamp=1.0, seq=7)
    raw = encode_bodies(snap, 1700000000.0, "cam0")
    doc = decode_bodies(raw)
    assert doc["v"] == 1 and doc["seq"] == 7 and doc["bodies"] == len(doc["tracks"]) >= 1
    assert all(len(t["body_velocity_mps"]) == 3 for t in doc["tracks"])  # the body's own velocity, per track
    assert "NaN" not in raw.decode() and "Infinity" not in raw.decode()
    with pytest.raises(ValueError):
        decode_bodies(json.dumps({**doc, "v": 2}))


def test_background_learn_command_writes_a_loadable_background(tmp_path: Path) -> None:
    from controller.config import load_config
    from softarm.cli import main

    cfg_file = tmp_path / "cfg.yaml"
    cfg_file.write_text(f"perception:\n  grid: 8\n  cache_dir: {tmp_path}\n")
    out = tmp_path / "bg.npz"
    assert main(["background", "learn", "--config", str(cfg_file), "--frames", "5", "--sweep",
                 "--out", str(out)]) == 0
    cfg = load_config(cfg_file)
    cam = PinholeCamera.from_config(cfg.camera)
    bg = load_background(out, background_key(cam, cfg.camera.depth_unit_m), (cam.height, cam.width))
    assert bg.frames == 5 and bg.known_fraction > 0.9
    assert main(["background", "learn", "--config", str(cfg_file), "--frames", "2"]) == 2


def test_point_filter_skips_an_outlier_and_restarts_after_a_persistent_jump() -> None:
    f = PointFilter()
    v = np.array([0.0, -1.0, 0.0])
    for k in range(10):
        f.step(np.array([0.5, 0.0, 0.0]) + v * k / 30, k / 30, 36.0, 0.008 ** 2, np.zeros(3), 4.0)
    assert f.current and np.linalg.norm(f.vel - v) < 0.1, f.vel
    f.step(np.array([0.5, -10 / 30 + 0.1, 0.0]), 10 / 30, 36.0, 0.008 ** 2, np.zeros(3), 4.0)  # 10 cm off: skipped
    assert not f.current and np.linalg.norm(f.vel - v) < 0.1
    for k in (11, 12):  # the point now lies 20 cm along: skipped once more, then (POINT_MISSES) it starts there
        f.step(np.array([0.5, 0.2, 0.0]) + v * k / 30, k / 30, 36.0, 0.008 ** 2, v, 4.0)
    assert f.hits == 1 and np.allclose(f.pos, np.array([0.5, 0.2, 0.0]) + v * 12 / 30)
    f.step(np.array([0.5, 0.2, 0.0]) + v * 13 / 30, 13 / 30, 36.0, 0.008 ** 2, v, 4.0)
    assert f.hits == 2 and np.linalg.norm(f.vel - v) < 0.1


def test_approach_is_not_the_sliding_patch_s_velocity() -> None:
    """A body closing on a link at 0.5 m/s whose leading patch slides toward the link along it at 0.4 m/s more
    (its nearest part changing): the patch's filter reads ~0.9 m/s; with the fitted centre and the centroid
    moving with the body, the approach is the median of the three, ~0.5 m/s."""
    segs = np.array([[[0.0, -0.5, 0.0], [0.0, 0.5, 0.0]]])
    radii = np.array([0.05])
    tr = Tracker(6.0, 0.3, 3)
    v, slide = np.array([-0.5, 0.0, 0.0]), np.array([-0.4, 0.0, 0.0])
    for k in range(15):
        body = np.array([0.6, 0.0, 0.0]) + v * k / 30
        lead = body + slide * k / 30
        m = BodyMeasurement(body + np.array([0.05, 0.0, 0.0]), lead, 0.0, 0, 200, lead, body)
        ((t, _m),) = tr.update([m], k / 30)
    ref = t.pos
    patch_only = closing_speed(ref, t.vel, segs, radii)
    assert patch_only is not None and patch_only > 0.8, patch_only
    a = approach_speed(t, ref, segs, radii)
    assert a is not None and abs(a - 0.5) < 0.05, a
    t.centre_f = PointFilter()  # no centre filter running: the patch's own
    assert approach_speed(t, ref, segs, radii) == pytest.approx(patch_only, abs=1e-6)


def test_body_velocity_of_a_standing_forearm_is_its_centroid_s_not_the_hopping_patch_s() -> None:
    """A forearm standing still while the arm moves nearby: its nearest part changes from one end to the other
    and back (the leading patch hops 7 cm, inside the gate), no sphere fits it. The patch's filter reads the
    hops as motion; the body's velocity is its centroid's, ~0. Moving at 1 m/s, the body's velocity is ~1 m/s."""
    for v in (np.zeros(3), np.array([-1.0, 0.0, 0.0])):
        tr = Tracker(6.0, 0.3, 3)
        speeds = []
        for k in range(30):
            body = np.array([0.3, 0.8, 0.0]) + v * k / 30
            lead = body + (np.array([0.0, -0.07, 0.0]) if (k // 3) % 2 else np.zeros(3))
            prev = tr.tracks[0].id if tr.tracks else 0
            ((t, _m),) = tr.update([_meas(body, lead, {prev: 200} if prev else None)], k / 30)
            if k >= 10:
                speeds.append((float(np.linalg.norm(t.vel)), float(np.linalg.norm(body_velocity(t) - v))))
        patch, err = np.array(speeds).T
        assert t.id == 1 and not t.centre_f.current  # one track, no centre fitted
        if not v.any():
            assert patch.max() > 0.3, patch  # the hops read as motion by the patch's filter
        assert err.max() < 0.08, err


# ------------------------------------------------------------------ handover and young tracks (session 7)

def _meas(body: np.ndarray, lead: np.ndarray, overlap: dict[int, int] | None = None,
          pixels: int = 200) -> BodyMeasurement:
    return BodyMeasurement(body, lead, 0.1, 0, pixels, lead, None, 1, overlap or {})


def test_track_goes_on_when_its_point_jumps_along_the_same_silhouette() -> None:
    """A body moving at 1 m/s whose tracked point jumps 12 cm along it (forearm to hand: out of the gate): with
    its silhouette covering the last one, the same track goes on with the body's velocity, one track; without
    that overlap it is another body (a new track from v = 0, the old one coasting beside it)."""
    v = np.array([-1.0, 0.0, 0.0])
    jump = np.array([0.0, 0.12, 0.0])
    for overlap in (True, False):
        tr = Tracker(6.0, 0.3, 3)
        for k in range(8):
            body = np.array([0.6, 0.0, 0.0]) + v * k / 30
            lead = body + (jump if k >= 6 else 0.0)
            prev = tr.tracks[0].id if tr.tracks else 0
            out = tr.update([_meas(body, lead, {prev: 150} if overlap and prev else None)], k / 30)
        if overlap:
            assert len(out) == 1, out
            t, m = out[0]
            assert m is not None and t.id == 1 and t.handovers == 1 and t.age == 8
            assert np.linalg.norm(t.vel - v) < 0.1, t.vel  # the centroid's velocity, not from zero
            assert np.allclose(t.pos, lead, atol=0.005)  # the track now follows the new point
            assert t.vv_seen < 0.25 ** 2  # and its approach speed stays reported
        else:
            assert sorted((t.id, t.missed, t.age) for t, _ in out) == [(1, 2, 8), (2, 0, 2)], out


def test_handover_takes_the_centroid_velocity_not_the_slide_before_the_jump() -> None:
    """The patch slid along the body (0.6 m/s more than the body) before it jumped out of the gate: the track
    goes on with the velocity of the silhouette's centroid, which moved with the body."""
    v, slide = np.array([-0.5, 0.0, 0.0]), np.array([0.0, 0.6, 0.0])
    tr = Tracker(6.0, 0.3, 3)
    for k in range(12):
        body = np.array([0.6, 0.0, 0.0]) + v * k / 30
        lead = body + slide * min(k, 10) / 30 + (np.array([0.0, -0.15, 0.0]) if k == 11 else 0.0)
        prev = tr.tracks[0].id if tr.tracks else 0
        ((t, _m),) = tr.update([_meas(body, lead, {prev: 180} if prev else None)], k / 30)
        if k == 10:
            assert np.linalg.norm(t.vel - v) > 0.3, t.vel  # the patch's filter took in the slide
    assert t.handovers == 1 and np.linalg.norm(t.vel - v) < 0.1, t.vel


def test_little_overlap_is_another_body() -> None:
    """A body appearing out of the gate that shares only a few pixels with the track's last silhouette (less
    than a quarter of the smaller one) is not handed the track."""
    tr = Tracker(6.0, 0.3, 3)
    for k in range(6):  # a standing body
        tr.update([_meas(np.array([0.6, 0.0, 0.0]), np.array([0.6, 0.0, 0.0]), {1: 200} if k else None)], k / 30)
    out = tr.update([_meas(np.array([0.6, 0.2, 0.0]), np.array([0.6, 0.2, 0.0]), {1: 40})], 6 / 30)
    assert sorted((t.id, t.missed, t.handovers) for t, _ in out) == [(1, 1, 0), (2, 0, 0)], out
    out = tr.update([_meas(np.array([0.6, 0.2, 0.0]), np.array([0.6, 0.2, 0.0]), {1: 60})], 7 / 30)
    assert sorted((t.id, t.missed, t.handovers) for t, _ in out) == [(1, 2, 0), (2, 0, 0)], out  # in 2's gate


def test_one_body_stays_one_track_through_gate_jumps(index_geom: tuple[object, object, PinholeCamera]) -> None:
    """End to end (BodyPerception): with a 1 cm gate a hand moving 2.5 cm per frame leaves it until the track's
    velocity is known; its silhouettes overlap, so it stays one body with one id, not a new track per jump."""
    m = _mapper(index_geom, _cfg(track_gate_m=0.01))
    assert m.bodies is not None
    m.bodies.set_background(_learn(m, Scene(room()), frames=6))
    q = np.array([-0.6, 0.0, 0.0])
    sim = SimDepthCamera(_cfg().camera, m.geom.arm, Scene(room()), seed=9)
    ids, counts = set(), []
    for k in range(8):
        sim.scene = Scene([*room(), Sphere((0.6 - 0.025 * k, 0.5, 0.0), 0.05)])
        snap = m.update(sim.render_metres(q).astype(np.float32), q, stamp=k / 30)
        ids |= {t.id for t in snap.tracks}
        counts.append(snap.bodies)
    assert counts == [1] * 8 and len(ids) == 1, (counts, ids)
    t = m.bodies.tracker.tracks[0]
    assert t.handovers >= 1 and np.linalg.norm(t.vel - np.array([-0.75, 0.0, 0.0])) < 0.1, t.vel


def test_young_track_withholds_its_approach_until_its_velocity_is_known() -> None:
    """A body closing at 1 m/s: the approach speed is None (unknown: the safety layer uses its human speed)
    while the track's velocity sigma exceeds the limit — its first frames — and then the estimate; with no
    limit it is reported from the second frame."""
    segs = np.array([[[0.0, -0.5, 0.0], [0.0, 0.5, 0.0]]])
    radii = np.array([0.05])
    v = np.array([-1.0, 0.0, 0.0])
    tr = Tracker(6.0, 0.3, 3)
    got, free, sig = [], [], []
    for k in range(6):
        p = np.array([0.6, 0.0, 0.0]) + v * k / 30
        ((t, _m),) = tr.update([_meas(p, p)], k / 30)
        got.append(approach_speed(t, t.pos, segs, radii, 0.25))
        free.append(approach_speed(t, t.pos, segs, radii))
        sig.append(math.sqrt(t.vv_seen))
    assert got[:3] == [None, None, None] and all(a is not None and abs(a - 1.0) < 0.15 for a in got[3:]), got
    assert free[0] is None and all(a is not None for a in free[1:])
    assert sig[1] > sig[2] > 0.25 >= sig[3], sig  # the filter's own sigma decides, not a frame count


def test_mapper_reports_the_approach_sigma_and_withholds_while_uncertain(
        index_geom: tuple[object, object, PinholeCamera]) -> None:
    m = _mapper(index_geom, _cfg())
    assert m.bodies is not None
    m.bodies.set_background(_learn(m, Scene(room()), frames=6))
    q = np.array([-0.6, 0.0, 0.0])
    sim = SimDepthCamera(_cfg().camera, m.geom.arm, Scene(room()), seed=9)
    seen = []
    for k in range(6):
        sim.scene = Scene([*room(), Sphere((0.6 - 0.02 * k, 0.5, 0.0), 0.05)])
        snap = m.update(sim.render_metres(q).astype(np.float32), q, stamp=k / 30)
        seen.append((snap.approach_mps, snap.tracks[0].approach_sigma_mps))
    assert [a is None for a, _ in seen] == [True, True, True, False, False, False], seen
    assert seen[0][1] is None and all(s is not None and s > 0.0 for _, s in seen[1:])
    doc = decode_bodies(encode_bodies(snap, 1700000000.0, "cam0"))
    assert doc["tracks"][0]["approach_sigma_mps"] == pytest.approx(seen[-1][1], abs=1e-3)


def test_approach_sigma_limit_is_validated() -> None:
    with pytest.raises(ConfigError, match="approach_sigma_max_mps"):
        config_from_dict({"perception": {"approach_sigma_max_mps": 0.0}})


def _track(approach: float | None, d: float = 0.1) -> BodyTrack:
    return BodyTrack(1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.01, 0.2, (0.0, 0.0, 0.0), d, 0, approach, 100, 5)


def test_vision_lost_guard_cannot_tell_from_a_track_whose_approach_is_unknown() -> None:
    """A young track near the arm (approach withheld) may be closing: the tracker cannot say it is not."""
    def snap(*tracks: BodyTrack) -> CObstacleSnapshot:
        return CObstacleSnapshot(occupied=np.zeros((2, 2, 2), bool), axes=(), stamp=0.0, tracks=tracks)

    assert tracker_says_approaching(snap(_track(None)), 0.5) is None
    assert tracker_says_approaching(snap(_track(None), _track(0.5)), 0.5) is True
    assert tracker_says_approaching(snap(_track(0.01)), 0.5) is False
    assert tracker_says_approaching(snap(_track(None, d=0.9)), 0.5) is None  # none within range
