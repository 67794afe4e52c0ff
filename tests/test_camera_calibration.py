"""Extrinsic self-calibration: the camera's pose recovered from the arm seen at measured q, and a camera
knocked while the service runs detected from the self-filter residual."""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from perception_helpers import small_config

from controller.config import load_config
from controller.control.arm_model import ArmModel
from controller.perception.calibration import (
    CalibrationView,
    calibrate,
    calibration_configurations,
    perturbed,
    rotation_angle_deg,
)
from controller.perception.camera_model import PinholeCamera
from controller.perception.precompute import build_index, geometry_from_config
from controller.perception.worker import PerceptionWorker
from drivers.camera.wire import DepthFrame
from sim.scene.camera import SimDepthCamera
from sim.scene.shapes import Scene, Sphere, preset
from softarm.cli import main


def _random_error(rng: np.random.Generator, shift_m: float, turn_deg: float) -> tuple[np.ndarray, np.ndarray]:
    s = rng.normal(size=3)
    r = rng.normal(size=3)
    return s * shift_m / np.linalg.norm(s), r * turn_deg / np.linalg.norm(r)


def _views(cfg_cam, arm: ArmModel, true_cam: PinholeCamera, scene: Scene, n: int, seed: int) -> list[CalibrationView]:
    sim = SimDepthCamera(cfg_cam, arm, scene, seed=seed)
    sim.cam = true_cam
    return [CalibrationView(sim.render_metres(q).astype(np.float32), q)
            for q in calibration_configurations(arm, n, seed=seed)]


@pytest.mark.parametrize(("seed", "scene", "camera"), [
    (101, "empty", {}),
    (202, "beside", {}),  # a person standing next to the arm in every view
    (303, "empty", {"position_m": (0.9, 0.8, 1.3), "look_at_m": (0.0, 0.3, 0.0), "roll_deg": 7.0}),
])
def test_perturbed_pose_is_recovered(seed: int, scene: str, camera: dict[str, object]) -> None:
    cfg = load_config()
    cam_cfg = replace(cfg.camera, **camera)  # type: ignore[arg-type]
    arm = ArmModel.from_config(cfg.robot)
    configured = PinholeCamera.from_config(cam_cfg)
    rng = np.random.default_rng(seed)
    shift, turn = _random_error(rng, 0.03, 2.0)
    truth = perturbed(configured, shift, turn)  # where the camera really is
    res = calibrate(_views(cam_cfg, arm, truth, preset(scene), 12, seed), arm, configured,
                    noise_m=cam_cfg.noise_m, max_range=cam_cfg.max_range_m)
    err_mm = 1e3 * float(np.linalg.norm(res.camera.position - truth.position))
    err_deg = rotation_angle_deg(res.camera.rotation, truth.rotation)
    assert err_mm <= 5.0 and err_deg <= 0.5, (err_mm, err_deg)
    assert res.converged
    assert res.agreement_before < 0.8 < 0.95 < res.agreement_after
    assert 1e-5 < float(res.std_position_m.max()) < 5e-3 and 1e-4 < float(res.std_rotation_deg.max()) < 0.5
    assert res.rms_m < 3 * cam_cfg.noise_m
    # the configuration written back reproduces the estimated pose
    again = PinholeCamera.from_config(res.camera_config(cam_cfg))
    assert np.allclose(again.position, res.camera.position, atol=2e-6)
    assert rotation_angle_deg(again.rotation, res.camera.rotation) < 1e-3


def test_look_at_and_roll_round_trip() -> None:
    cam = PinholeCamera.from_config(load_config().camera)
    rng = np.random.default_rng(4)
    for _ in range(20):
        c = perturbed(cam, rng.normal(0, 0.2, 3), rng.normal(0, 20, 3))
        look, roll = c.look_at_roll(1.3)
        cc = replace(load_config().camera, position_m=tuple(c.position), look_at_m=tuple(look), roll_deg=roll)
        back = PinholeCamera.from_config(cc)
        assert rotation_angle_deg(back.rotation, c.rotation) < 1e-6


def test_too_few_arm_pixels_is_a_clear_error() -> None:
    cfg = load_config()
    arm = ArmModel.from_config(cfg.robot)
    cam = PinholeCamera.from_config(cfg.camera)
    flat = np.full((cfg.camera.height, cfg.camera.width), 1.5, dtype=np.float32)
    with pytest.raises(ValueError, match="arm pixels"):
        calibrate([CalibrationView(flat, np.zeros(3)), CalibrationView(flat, np.ones(3) * 0.2)], arm, cam)


def _write_cfg(tmp_path: Path) -> Path:
    p = tmp_path / "cell.yaml"
    p.write_text("camera:\n  name: cam0\n  position_m: [0.0, 0.35, 1.6]\n  look_at_m: [0.0, 0.35, 0.0]\n"
                 "perception:\n  grid: 8\n", encoding="utf-8")
    return p


def test_command_reports_and_writes_only_on_request(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _write_cfg(tmp_path)
    before = p.read_text()
    rec = tmp_path / "views.npz"
    args = ["calibrate", "camera", "--config", str(p), "--views", "8", "--seed", "5",
            "--sim-shift", "0.02", "0.01", "-0.02", "--sim-turn", "-1.0", "1.5", "0.5"]
    assert main([*args, "--json", "--save", str(rec)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["ok"] and rep["sim_error_mm"] <= 5.0 and rep["sim_error_deg"] <= 0.5
    assert p.read_text() == before, "the config changed without --write"
    # the recording gives the same answer, and --write puts it into the file
    assert main(["calibrate", "camera", "--config", str(p), "--source", f"recording:{rec}", "--write"]) == 0
    cfg = load_config(p)
    truth = perturbed(PinholeCamera.from_config(load_config().camera), [0.02, 0.01, -0.02], [-1.0, 1.5, 0.5])
    got = PinholeCamera.from_config(cfg.camera)
    assert np.linalg.norm(got.position - truth.position) <= 5e-3
    assert rotation_angle_deg(got.rotation, truth.rotation) <= 0.5
    assert (tmp_path / "cell.yaml.bak").read_text() == before
    assert cfg.perception.grid == 8, "other keys survive the rewrite"


def test_write_without_a_config_file_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "camera", "--write"]) == 2
    assert "--config" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- knocked camera

@pytest.fixture(scope="module")
def worker_cfg():
    cfg = small_config(grid=8, width=160)
    geom, cam = geometry_from_config(cfg)
    return cfg, build_index(geom, cam)


def _df(seq: int, unit: float, counts: np.ndarray) -> DepthFrame:
    """Stamped after rendering: under load a render can take long enough for admission to call it old."""
    return DepthFrame("cam0", seq, time.time(), unit, counts)


def test_knocked_camera_is_detected_and_makes_vision_stale(worker_cfg) -> None:
    cfg, index = worker_cfg
    arm = ArmModel.from_config(cfg.robot)
    t = [0.0]
    q_now = [np.zeros(3)]
    worker = PerceptionWorker(cfg, index=index, q_source=lambda: q_now[0], clock=lambda: t[0])
    sim = SimDepthCamera(cfg.camera, arm, preset("hand"), seed=3)  # a hand moving in front of the arm too
    qs = np.stack([0.5 * np.sin(np.linspace(0, 6, 60) + k) for k in range(3)], axis=1)
    for i, q in enumerate(qs):
        q_now[0] = q
        t[0] = i / 30
        worker.process(_df(i, cfg.camera.depth_unit_m, sim.render_counts(q, i / 30)))
        assert not worker.vision_stale(), f"frame {i}: camera in place but reported moved"
    assert worker.stats()["pose_residual"] < 0.05 and worker.stats()["camera_moved"] == 0.0
    # knock it: 3 cm and 2 degrees, the service keeps running
    rng = np.random.default_rng(8)
    shift, turn = _random_error(rng, 0.03, 2.0)
    sim.cam = perturbed(sim.cam, shift, turn)
    moved_at = None
    for i, q in enumerate(qs):
        q_now[0] = q
        t[0] = 2.0 + i / 30
        snap = worker.process(_df(100 + i, cfg.camera.depth_unit_m, sim.render_counts(q)))
        assert snap is not None
        if worker.vision_stale() and moved_at is None:
            moved_at = i
    assert moved_at is not None and moved_at <= 20, moved_at
    st = worker.stats()
    assert st["camera_moved"] == 1.0 and st["pose_residual"] > 0.15 and st["vision_stale"] == 1.0
    assert snap.stats["pose_residual"] > 0.15


def test_hand_in_front_of_the_arm_is_not_a_moved_camera(worker_cfg) -> None:
    cfg, index = worker_cfg
    arm = ArmModel.from_config(cfg.robot)
    q = np.array([0.3, -0.4, 0.5])
    worker = PerceptionWorker(cfg, index=index, q_source=lambda: q, clock=lambda: 0.0)
    p = arm.joint_positions(q)
    # a big hand right in front of link 2 and 3, 15 cm towards the camera: most of the arm hidden
    scene = Scene([*preset("empty").static, Sphere((float(p[2, 0]), float(p[2, 1]), 0.15), 0.12)])
    sim = SimDepthCamera(cfg.camera, arm, scene, seed=1)
    for i in range(40):
        worker.process(_df(i, cfg.camera.depth_unit_m, sim.render_counts(q)))
    assert worker.pose_monitor.last is not None and worker.pose_monitor.last.occluded > 20
    assert worker.stats()["camera_moved"] == 0.0


# ---------------------------------------------------------------------------------------------- live (Zenoh)

def test_live_calibration_moves_the_arm_and_pairs_settled_frames(tmp_path: Path) -> None:
    """``--source live`` against a stand-in service: it answers cmd/move by moving q there over 0.3 s,
    publishes telemetry state (q, qd) and depth frames rendered at its q by a camera that is really 2.5 cm /
    1.5 degrees off the configured pose; the command must move through the views and recover the pose."""
    import subprocess
    import sys
    import threading

    from controller.service.telemetry import SCHEMA_VERSION, keys
    from drivers.camera.publisher import DepthPublisher
    from drivers.zenoh_session import free_tcp_port, open_session

    cfg = load_config()
    arm = ArmModel.from_config(cfg.robot)
    truth = perturbed(PinholeCamera.from_config(cfg.camera), [0.015, -0.01, 0.017], [0.9, -1.0, 0.6])
    sim = SimDepthCamera(cfg.camera, arm, preset("empty"), seed=4)
    sim.cam = truth
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    s = open_session(listen=[ep], connect=[])
    k = keys(cfg.zenoh.robot)
    state = {"q": np.zeros(3), "from": np.zeros(3), "to": np.zeros(3), "t0": 0.0, "moves": 0}
    lock = threading.Lock()

    def on_move(sample: object) -> None:
        doc = json.loads(sample.payload.to_bytes())  # type: ignore[attr-defined]
        with lock:
            state.update({"from": state["q"].copy(), "to": np.asarray(doc["q"], float), "t0": time.time()})
            state["moves"] += 1

    sub = s.declare_subscriber(f"{k['cmd']}/move", on_move)
    pub_state = s.declare_publisher(k["state"])
    cam_pub = DepthPublisher(s, cfg.zenoh.robot, cfg.camera.name, cfg.camera.depth_unit_m)
    stop = threading.Event()

    def plant() -> None:
        n = 0
        while not stop.is_set():
            with lock:
                a = min(1.0, (time.time() - state["t0"]) / 0.3)
                q_prev = state["q"].copy()
                state["q"] = state["from"] + a * (state["to"] - state["from"])
                q = state["q"].copy()
            qd = (q - q_prev) / 0.02
            pub_state.put(json.dumps({"v": SCHEMA_VERSION, "q": q.tolist(), "qd": qd.tolist()}))
            if n % 2 == 0:
                cam_pub.publish(sim.render_counts(q))
            n += 1
            time.sleep(0.02)

    th = threading.Thread(target=plant, daemon=True)
    th.start()
    cfg_file = _write_cfg(tmp_path)
    try:
        p = subprocess.run([sys.executable, "-m", "softarm", "calibrate", "camera", "--config", str(cfg_file),
                            "--source", "live", "--views", "6", "--settle-s", "0.2", "--json", "--connect", ep],
                           capture_output=True, text=True, timeout=180)
    finally:
        stop.set()
        th.join(5)
        sub.undeclare()
        pub_state.undeclare()
        cam_pub.close()
        s.close()
    assert p.returncode == 0, p.stderr
    assert state["moves"] == 6 and p.stderr.count("view ") == 6
    rep = json.loads(p.stdout)
    est = PinholeCamera.from_config(replace(cfg.camera, position_m=tuple(rep["config"]["position_m"]),
                                            look_at_m=tuple(rep["config"]["look_at_m"]),
                                            roll_deg=rep["config"]["roll_deg"]))
    assert np.linalg.norm(est.position - truth.position) <= 5e-3
    assert rotation_angle_deg(est.rotation, truth.rotation) <= 0.5
