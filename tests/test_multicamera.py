"""Two cameras: per-cell fusion (occupied if any sees it, grey only if all hide it), one index per camera,
per-camera frame age, the loss (or knock) of one camera degrading to the other, the second simulated view."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from controller.config import load_config
from controller.control.arm_model import ArmModel
from controller.perception.calibration import perturbed
from controller.perception.cobstacle import CObstacleSnapshot, grid_axes
from controller.perception.fusion import FusedWorker, fuse
from controller.perception.precompute import build_index, geometry_from_config
from controller.perception.vision import service_worker
from drivers.camera.wire import DepthFrame
from sim.runners.vision_lockstep import SimVision
from sim.scene.camera import SimDepthCamera, second_view
from sim.scene.shapes import preset

Q = np.array([0.3, -0.4, 0.5])


def _snap(occ: list[int], grey: list[int], dist: float | None = None, **kw: object) -> CObstacleSnapshot:
    axes = grid_axes([1.0], 4)
    o = np.array(occ, dtype=bool)
    g = np.array(grey, dtype=bool)
    return CObstacleSnapshot(o | g, axes, 1.0, 1, g, dist, {"update_ms": 1.0}, **kw)  # type: ignore[arg-type]


def test_fusion_rules_per_cell() -> None:
    # cell:    0: A occ        1: A grey, B free   2: both grey   3: A grey, B occ
    a = _snap([1, 0, 0, 0], [0, 1, 1, 1], 0.4)
    b = _snap([0, 0, 0, 1], [0, 0, 1, 0], 0.2)
    f = fuse([a, b], ["a", "b"])
    assert f.occluded is not None
    assert f.occluded.tolist() == [False, False, True, False]
    assert f.occupied.tolist() == [True, False, True, True]  # grey policy "occupied" inferred: grey counts
    assert f.min_distance_m == 0.2 and f.stats["cameras_fused"] == 2.0 and f.stats["a.update_ms"] == 1.0
    f2 = fuse([a, b], grey_counts=False)
    assert f2.occupied.tolist() == [True, False, False, True]
    assert fuse([a]).occupied.tolist() == a.occupied.tolist()


def test_fusion_body_fields_are_unknown_if_any_camera_does_not_know() -> None:
    a = _snap([0] * 4, [0] * 4, separation_m=0.3, approach_mps=0.5, nearest_link=1, bodies=1)
    b = _snap([0] * 4, [0] * 4, separation_m=0.6, approach_mps=0.0, nearest_link=2, bodies=1)
    f = fuse([a, b])
    assert (f.separation_m, f.nearest_link, f.approach_mps) == (0.3, 1, 0.5)
    assert fuse([a, _snap([0] * 4, [0] * 4)]).separation_m is None


@pytest.fixture(scope="module")
def two():
    cfg = load_config()
    cfg = replace(cfg, perception=replace(cfg.perception, grid=16), extra_cameras=(second_view(cfg.camera),))
    indexes = {c.name: build_index(*geometry_from_config(cfg, c)) for c in cfg.cameras}
    return cfg, indexes


def _frame(cfg, cam, scene: str, seq: int, q=Q, sim_cam=None) -> DepthFrame:
    sim = SimDepthCamera(cam, ArmModel.from_config(cfg.robot), preset(scene), seed=seq)
    if sim_cam is not None:
        sim.cam = sim_cam
    counts = sim.render_counts(q, 1.0)
    return DepthFrame(cam.name, seq, time.time(), cam.depth_unit_m, counts)  # stamped after the render


def test_second_view_shrinks_the_grey_region(two) -> None:
    cfg, indexes = two
    fw = FusedWorker(cfg, q_source=lambda: Q, indexes=indexes, clock=lambda: 0.0)
    w0, w1 = fw.workers
    s0 = w0.process(_frame(cfg, cfg.cameras[0], "occluder", 1))
    assert s0 is not None and s0.occluded is not None
    s1 = w1.process(_frame(cfg, cfg.cameras[1], "occluder", 1))
    assert s1 is not None and s1.occluded is not None
    f = fw.latest()
    assert f is not None and f.occluded is not None and fw.used == ("cam0", "cam1")
    assert s0.occluded.sum() > 0.2 * s0.occluded.size, "the held hand should hide much from the frontal camera"
    assert f.occluded.sum() < 0.25 * s0.occluded.sum()
    assert not (f.occluded & ~(s0.occluded & s1.occluded)).any(), "grey only where both hide it"
    seen0, seen1 = s0.occupied & ~s0.occluded, s1.occupied & ~s1.occluded
    assert not ((seen0 | seen1) & ~f.occupied).any(), "an obstacle either camera sees stays occupied"


def test_one_camera_lost_degrades_to_the_other_not_to_blind(two) -> None:
    cfg, indexes = two
    t = [0.0]
    fw = FusedWorker(cfg, q_source=lambda: Q, indexes=indexes, clock=lambda: t[0])
    w0, w1 = fw.workers
    w0.process(_frame(cfg, cfg.cameras[0], "beside", 1))
    w1.process(_frame(cfg, cfg.cameras[1], "beside", 1))
    assert fw.used == ("cam0", "cam1") and not fw.vision_stale(t[0])
    for k in range(2, 12):  # cam1 goes silent; cam0 keeps delivering
        t[0] = k * 0.1
        w0.process(_frame(cfg, cfg.cameras[0], "beside", k))
    st = fw.stats()
    assert fw.used == ("cam0",) and not fw.vision_stale(t[0])
    assert st["cameras_fresh"] == 1.0 and st["cam1.vision_stale"] == 1.0 and st["cam1.frame_age_ms"] > 900
    assert st["cam0.frame_age_ms"] < st["cam1.frame_age_ms"]
    snap = fw.latest()
    assert snap is not None and snap.stats["cameras_fused"] == 1.0 and snap.stats["cameras_stale"] == 1.0
    assert snap.occupied.any()
    t[0] = 5.0  # both silent now
    assert fw.vision_stale(t[0])


def test_knocked_camera_is_left_out_of_the_fusion(two) -> None:
    cfg, indexes = two
    fw = FusedWorker(cfg, q_source=lambda: Q, indexes=indexes, clock=lambda: 0.0)  # no staleness: only the knock
    w0, w1 = fw.workers
    knocked = perturbed(w1.mapper.cam, [0.03, -0.02, 0.01], [1.5, 1.0, -1.0])
    for k in range(1, 16):
        w0.process(_frame(cfg, cfg.cameras[0], "empty", k))
        w1.process(_frame(cfg, cfg.cameras[1], "empty", k, sim_cam=knocked))
    st = fw.stats()
    assert st["cam1.camera_moved"] == 1.0 and st["cam0.camera_moved"] == 0.0
    assert fw.used == ("cam0",) and not fw.vision_stale()
    snap = fw.latest()
    assert snap is not None and snap.stats["pose_residual"] > 0.15  # reported although left out


def test_service_worker_fuses_when_cameras_are_a_list(two) -> None:
    cfg, indexes = two

    class Svc:
        cforce = type("CF", (), {"prepare": staticmethod(lambda s: prepared.append(s))})()

        @staticmethod
        def joint_state() -> np.ndarray:
            return Q

        @staticmethod
        def joint_state_at(_t: float) -> np.ndarray:
            return Q

    prepared: list[CObstacleSnapshot] = []
    w = service_worker(cfg, Svc(), None, publish_picture=False, indexes=indexes)
    assert isinstance(w, FusedWorker) and "camera/cam1/depth" in w.key
    w.workers[1].process(_frame(cfg, cfg.cameras[1], "beside", 1))
    assert prepared and prepared[-1] is w.latest()


def test_sim_vision_two_cameras_and_a_dropped_one(two) -> None:
    cfg, indexes = two
    q = Q.copy()
    v = SimVision(cfg, preset("occluder"), lambda: q, indexes=indexes)
    assert [c.name for c in v.cams] == ["cam0", "cam1"]
    v.drop_camera("cam1", at_s=0.5)
    t = 0.0
    while t < 1.2:
        v.hook(t)
        t += 0.01
    used = [e["cameras"] for e in v.log]
    assert used[0] == 2 or used[1] == 2
    assert used[-1] == 1, "after cam1 stopped the map comes from cam0 alone"
    assert v.log[-1]["occluded"] > max(e["occluded"] for e in v.log[:5])  # cam0 alone: the grey is back
    # issue 20: what the dropped camera last saw occupied stays in the fused map (the FusedWorker's memory),
    # except where the live camera observes the cell free (it covers it, and sees neither obstacle nor shadow)
    last1, fused, own = v.cams[1].snapshot, v.latest(), v.cams[0].snapshot
    assert last1 is not None and fused is not None and own is not None and own.occluded is not None
    seen1 = last1.occupied & ~last1.occluded if last1.occluded is not None else last1.occupied
    observed = ~own.occupied & ~own.occluded
    assert v.cams[0].mapper.uncovered is None  # this view covers the whole workspace at every cell
    assert seen1.any() and not (seen1 & ~observed & ~fused.occupied).any()
    assert observed.any(), "cam0 sees free cells, into which the memory has grown (1.6 m/s for 0.7 s)"
    assert not (fused.occupied & observed).any(), "a live free view is not overruled by the memory"
    assert fused.stats["cameras_remembered"] == 1.0 and v.memory.remembered == ("cam1",)


def test_camera_memory_kept_where_no_live_camera_observes_the_cell() -> None:
    """The dead camera's occupancy survives in cells the live camera hides (its grey, which includes what it
    does not cover) and is cleared where it sees the cell free; grey policy ``ignore`` shows the kept cells."""
    from controller.perception.fusion import CameraMemory

    cfg = load_config()
    cfg = replace(cfg, perception=replace(cfg.perception, grid=4, grey_policy="ignore"),
                  extra_cameras=(second_view(cfg.camera),))
    mem = CameraMemory(cfg, None)  # no arm state: no growth, the memory is the last seen occupancy as it was
    shape = (4, 4, 4)
    dead = _snap([1] * 64, [0] * 64)  # cam1 last saw everything occupied
    dead = replace(dead, occupied=np.ones(shape, bool), occluded=np.zeros(shape, bool), stamp=0.0)
    live_grey = np.zeros(shape, bool)
    live_grey[0] = live_grey[3] = True  # cam0 hides the first q1 bin and does not cover the last
    live = replace(dead, occupied=np.zeros(shape, bool), occluded=live_grey)
    out = mem.apply(live, [("cam0", live, True), ("cam1", dead, False)], 0.1, live={"cam0": live})
    assert (out.occupied == live_grey).all()
    # without the live snapshots (older callers) nothing is cleared
    assert mem.apply(live, [("cam0", live, True), ("cam1", dead, False)], 0.1).occupied.all()


def test_cells_a_camera_does_not_cover_are_grey_not_free() -> None:
    """A camera turned so that part of the workspace leaves its image: those cells are grey (unknown), never
    free, so another camera's grey is not cleared by a view that does not contain the cell."""
    from controller.perception.mapper import CObstacleMapper

    cfg = load_config()
    cam = replace(cfg.camera, look_at_m=(0.6, 0.35, 0.0))  # looking past the arm's right side
    cfg = replace(cfg, perception=replace(cfg.perception, grid=8), camera=cam)
    geom, pc = geometry_from_config(cfg, cam)
    m = CObstacleMapper(build_index(geom, pc), geom, pc, cfg.perception, cam)
    assert m.uncovered is not None and 0.05 < m.uncovered.mean() < 0.95
    depth = np.full((pc.height, pc.width), 3.0, dtype=np.float32)  # an empty room: a far wall, nothing else
    snap = m.update(depth, None)
    assert snap.occluded is not None and not (m.uncovered & ~snap.occluded).any()
    assert snap.occupied[m.uncovered].all()  # grey policy "occupied": the C-Force repels from them
    assert not snap.occupied[~m.uncovered].all()

def test_neither_view_marks_the_arm_itself() -> None:
    """The second view must not turn the arm (or the table it stands over) into a ghost at the arm's own
    configuration: that would hold the arm off every target near it (at the experiments' 32^3 grid; at 16^3
    a cell's own extent widens the margin so far that the table near the base can reach the arm's cell)."""
    from controller.perception.mapper import CObstacleMapper

    cfg = load_config()
    cfg = replace(cfg, perception=replace(cfg.perception, grid=32), extra_cameras=(second_view(cfg.camera),))
    indexes = {c.name: build_index(*geometry_from_config(cfg, c)) for c in cfg.cameras}
    arm = ArmModel.from_config(cfg.robot)
    rng = np.random.default_rng(5)
    for cam in cfg.cameras:
        geom, pc = geometry_from_config(cfg, cam)
        m = CObstacleMapper(indexes[cam.name], geom, pc, cfg.perception, cam)
        sim = SimDepthCamera(cam, arm, preset("empty"), seed=2)
        for _ in range(12):
            q = rng.uniform(-0.9, 0.9, 3)
            snap = m.update(sim.render_metres(q).astype(np.float32), q)
            idx = tuple(int(np.argmin(np.abs(a - v))) for a, v in zip(geom.axes, q, strict=True))
            assert not snap.occupied[idx], (cam.name, q)


def test_fused_worker_publishes_the_fused_bodies_once(two) -> None:
    """In fused mode the per-camera workers publish no bodies; the fused worker publishes one message per
    fusion with the fused body fields and the cameras it fused."""
    from controller.perception.bodies_msg import bodies_key, decode_bodies
    from drivers.zenoh_session import free_tcp_port, open_session

    cfg, indexes = two
    assert cfg.perception.bodies
    # both cameras fresh at the second fusion even when this machine is slow between the two frames
    cfg = replace(cfg, perception=replace(cfg.perception, stale_after_ms=10_000.0))
    session = open_session(listen=[f"tcp/127.0.0.1:{free_tcp_port()}"], connect=[])
    got: list[bytes] = []
    sub = session.declare_subscriber(bodies_key(cfg.zenoh.robot), lambda s: got.append(s.payload.to_bytes()))
    w = FusedWorker(cfg, session=session, q_source=lambda: Q, publish_picture=True, indexes=indexes)
    w.start()
    try:
        assert all(x._bodies_pub is None for x in w.workers)
        w.workers[0].process(_frame(cfg, cfg.cameras[0], "beside", 1))
        w.workers[1].process(_frame(cfg, cfg.cameras[1], "beside", 1))
        end = time.monotonic() + 15.0
        while len(got) < 2 and time.monotonic() < end:
            time.sleep(0.02)
        docs = [decode_bodies(g) for g in got]
        assert [d["camera"] for d in docs] == ["cam0", "cam0+cam1"]
        fused = w.latest()
        assert fused is not None
        assert docs[-1]["bodies"] == fused.bodies and docs[-1]["seq"] == fused.seq
        assert len(docs[-1]["tracks"]) == len(fused.tracks)
    finally:
        w.stop()
        sub.undeclare()
        session.close()


@pytest.mark.parametrize("scene", ["beside", "occluder", "between"])
def test_joint_mapping_equals_the_fusion_of_separate_mappings(two, scene: str) -> None:
    """map_jointly (the second camera's scan continues the first's occupancy) gives cell for cell what
    fusing two separate updates gives, occupied and grey, with either grey policy."""
    from controller.perception.fusion import map_jointly
    from controller.perception.mapper import CObstacleMapper

    cfg, indexes = two
    arm = ArmModel.from_config(cfg.robot)
    rng = np.random.default_rng(11)
    for policy in ("occupied", "ignore"):
        per = replace(cfg.perception, grey_policy=policy)
        sep, jnt = ([CObstacleMapper(indexes[c.name], *geometry_from_config(cfg, c), per, c) for c in cfg.cameras]
                    for _ in range(2))
        sims = [SimDepthCamera(c, arm, preset(scene), seed=k) for k, c in enumerate(cfg.cameras)]
        for k in range(4):
            q = rng.uniform(-0.8, 0.8, 3)
            depths = [s.render_metres(q).astype(np.float32) for s in sims]
            snaps = [m.update(d, q, stamp=1.0 + k, seq=k) for m, d in zip(sep, depths, strict=True)]
            want = fuse(snaps, ["cam0", "cam1"], grey_counts=policy == "occupied")
            got = map_jointly(jnt, [(d, q, 1.0 + k, k) for d in depths], ["cam0", "cam1"],
                              grey_counts=policy == "occupied")
            assert np.array_equal(got.occupied, want.occupied), (scene, policy, k)
            want_grey = want.occluded if want.occluded is not None else np.zeros_like(want.occupied)
            assert got.occluded is not None and np.array_equal(got.occluded, want_grey), (scene, policy, k)
            assert got.min_distance_m == want.min_distance_m
            assert (got.separation_m, got.bodies, got.nearest_link) == (want.separation_m, want.bodies,
                                                                       want.nearest_link)
            assert got.stats["occupied_cells"] == want.stats["occupied_cells"]
            assert got.stats["occluded_cells"] == want.stats["occluded_cells"]


def test_a_hole_in_one_view_is_grey_so_the_other_view_clears_it(two) -> None:
    """Unknown pixels (a large dropout on the wall behind the arm) make the poses covering them grey, never
    occupied: a second camera that sees those cells free clears them, and the fusion equals the clear view."""
    from controller.perception.mapper import CObstacleMapper

    cfg, indexes = two
    cam = cfg.cameras[0]
    m_hole, m_clear = (CObstacleMapper(indexes[cam.name], *geometry_from_config(cfg, cam), cfg.perception, cam)
                       for _ in range(2))
    sim = SimDepthCamera(cam, ArmModel.from_config(cfg.robot), preset("empty"), seed=4)
    depth = sim.render_metres(None, noise=False).astype(np.float32)
    holed = depth.copy()
    h, w = holed.shape
    holed[h // 4:h // 2, w // 4:w // 2] = 0.0  # 30 x 20 px without depth, on the wall behind the arm plane
    clear = m_clear.update(depth, None)
    hole = m_hole.update(holed, None)
    assert hole.occluded is not None and clear.occluded is not None
    assert hole.stats["unknown_pixels"] > 0 and hole.occluded.sum() > clear.occluded.sum()
    # what the hole adds is grey only: its seen occupancy is the clear view's
    assert np.array_equal(hole.occupied & ~hole.occluded, clear.occupied & ~clear.occluded)
    fused = fuse([hole, clear], ["hole", "clear"], grey_counts=True)
    assert np.array_equal(fused.occupied, clear.occupied)


class _FakeWorker:
    """A camera's worker reduced to what the fusion reads: name, latest snapshot, staleness, pose monitor."""

    def __init__(self, name: str, clock) -> None:
        self.camera = type("Cam", (), {"name": name})()
        self.pose_monitor = type("Pose", (), {"untrusted": False, "residual": float("nan")})()
        self.snap: CObstacleSnapshot | None = None
        self.last = -1e9
        self.clock = clock

    def deliver(self, snap: CObstacleSnapshot) -> None:
        self.snap, self.last = snap, self.clock()

    def latest(self) -> CObstacleSnapshot | None:
        return self.snap

    def vision_stale(self, now: float | None = None) -> bool:
        return self.snap is None or (self.clock() if now is None else now) - self.last > 0.25


def test_a_stopped_camera_s_last_occupancy_stays_grown_until_it_is_back(two) -> None:
    """Issue 20: a body only the camera that died saw is not forgotten: its last seen occupancy stays in the
    fused map, grown at the assumed human speed (never into the arm's cell box), until its frames return."""
    cfg, indexes = two
    # growth seen step by step; grey not counted as occupied, so the memory's growth inside cam0's grey shows
    cfg = replace(cfg, perception=replace(cfg.perception, fallback_human_speed_mps=0.3, grey_policy="ignore"))
    t = [0.0]
    fw = FusedWorker(cfg, q_source=lambda: Q, indexes=indexes, clock=lambda: t[0])
    w0, w1 = _FakeWorker("cam0", lambda: t[0]), _FakeWorker("cam1", lambda: t[0])
    fw.workers = [w0, w1]  # type: ignore[list-item]
    axes = grid_axes(ArmModel.from_config(cfg.robot).limits, 16)
    body = np.zeros((16, 16, 16), dtype=bool)
    body[0:2, 13:15, :] = True  # a body only cam1 sees, far from Q's cell (10, 4, 11):
    hidden0 = np.zeros_like(body)
    hidden0[0:9, 7:16, :] = True  # cam0 hides (or does not cover) that corner of C-space
    grey = np.zeros_like(body)
    grey[15, :, :] = True  # cam1's grey: not kept (its views are old)
    empty = np.zeros_like(body)

    def snap(occ, gr, seq):
        return CObstacleSnapshot(occ | gr, axes, t[0], seq, gr)

    w0.deliver(snap(empty, hidden0, 1))
    w1.deliver(snap(body, grey, 1))
    fw._on_snapshot(w1, w1.snap)  # type: ignore[arg-type]
    assert fw.used == ("cam0", "cam1") and fw.remembered == ()
    counts = []
    for k in range(2, 30):  # cam1 goes silent; cam0 keeps delivering its view (free but for hidden0)
        t[0] = k * 0.05
        w0.deliver(snap(empty, hidden0, k))
        fw._on_snapshot(w0, w0.snap)  # type: ignore[arg-type]
        f = fw.latest()
        assert f is not None
        if w1.vision_stale(t[0]):
            assert fw.used == ("cam0",) and fw.remembered == ("cam1",)
            assert not (body & ~f.occupied).any(), "what the dead camera saw stays occupied"
            assert not f.occupied[15, 8, 8], "its grey is not kept"
            assert f.stats["cameras_remembered"] == 1.0
            counts.append(int(f.occupied.sum()))
    assert len(counts) >= 5 and counts[-1] > counts[0]
    assert all(b >= a for a, b in zip(counts[:-1], counts[1:], strict=True))
    f = fw.latest()
    assert f is not None and 0.0 < f.stats["remembered_growth_m"] <= cfg.perception.fallback_growth_max_m
    i = tuple(int(np.argmin(np.abs(a - q))) for a, q in zip(axes, Q, strict=True))
    assert not f.occupied[i], "never grown over the arm's own cell"
    t[0] += 0.05  # cam1 back with an empty view: the memory goes
    w1.deliver(snap(empty, empty, 20))
    fw._on_snapshot(w1, w1.snap)  # type: ignore[arg-type]
    f = fw.latest()
    assert fw.remembered == () and fw.used == ("cam0", "cam1")
    assert f is not None and not f.occupied.any() and "cameras_remembered" not in f.stats


def test_suite_twin_with_one_of_two_cameras_killed(two, tmp_path) -> None:
    """``run_suite(kill_camera=...)``: the twin loses only that camera, so vision does not go stale after the
    kill (the map degrades to the other camera) while with every camera killed it does; a bad name is refused
    up front."""
    from sim.experiments.hand_scenario import HandScenario, run_hand
    from sim.experiments.suite import run_suite

    cfg, indexes = two
    kw = {"methods": ["md"], "policies": ["MAX"], "grid": 16, "workers": 1, "duration_s": 2.0}
    with pytest.raises(ValueError, match="cam9"):
        run_suite(tmp_path / "bad", 1, cfg, camera_kill_before_s=0.5, kill_camera="cam9", **kw)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="camera_kill_before_s"):
        run_suite(tmp_path / "bad2", 1, cfg, kill_camera="cam1", **kw)  # type: ignore[arg-type]
    doc = run_suite(tmp_path / "one", 1, cfg, first_seed=7, camera_kill_before_s=0.5, kill_camera="cam1",
                    **kw)  # type: ignore[arg-type]
    (row,) = doc["runs"]
    twin = row["camera_killed"]
    assert twin["camera_kill_name"] == "cam1" and twin["camera_kill_s"] is not None
    assert "md/MAX/cam1-killed" in doc["summary"] and doc["kill_camera"] == "cam1"
    assert "Camera cam1 (only) killed" in (tmp_path / "one" / "summary.md").read_text()

    from sim.runners.vision_lockstep import experiment_config

    sc = HandScenario(**{**doc["scenarios"][0], "camera_kill_s": 0.5})
    ecfg = experiment_config(cfg, grid=16)

    def lost_after_kill(name: str | None) -> list[float]:
        sc_k = HandScenario(**{**doc["scenarios"][0], "camera_kill_s": 0.5, "camera_kill_name": name})
        r = run_hand(ecfg, sc_k, "md", "MAX", indexes[cfg.camera.name], keep_trace=False)
        return [t for t, mode, _h in r.fallback if mode and t > sc.camera_kill_s]

    assert lost_after_kill("cam1") == [], "one camera left: vision stays up, no vision-lost fallback"
    assert lost_after_kill(None), "every camera dead: the vision-lost fallback engages"
