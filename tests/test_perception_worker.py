"""Camera publisher -> Zenoh (loopback) -> perception worker -> snapshot; staleness; refused frames."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from perception_helpers import small_config

from controller.config import dump_config
from controller.control.arm_model import ArmModel
from controller.perception.bodies_msg import bodies_key, decode_bodies
from controller.perception.picture import decode_picture
from controller.perception.precompute import build_index, geometry_from_config
from controller.perception.worker import PerceptionWorker
from drivers.camera.publisher import DepthPublisher
from drivers.camera.wire import DepthFrame
from drivers.zenoh_session import free_tcp_port, open_session
from sim.scene.camera import SimDepthCamera
from sim.scene.shapes import Scene, preset, wall

Q = np.array([0.3, -0.4, 0.5])


@pytest.fixture()
def listener() -> Iterator[tuple[Any, str]]:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    s = open_session(listen=[ep], connect=[])
    yield s, ep
    s.close()


def _wait(pred: Any, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return False


def test_round_trip_publisher_to_worker_snapshot(listener: tuple[Any, str]) -> None:
    session, ep = listener
    cfg = small_config(grid=16, width=80)
    geom, cam = geometry_from_config(cfg)
    worker = PerceptionWorker(cfg, session=session, q_source=lambda: Q, index=build_index(geom, cam),
                              publish_picture=True)
    bodies: list[bytes] = []
    bsub = session.declare_subscriber(bodies_key(cfg.zenoh.robot), lambda x: bodies.append(x.payload.to_bytes()))
    worker.start()
    pub_session = open_session(connect=[ep])
    try:
        pub = DepthPublisher(pub_session, cfg.zenoh.robot, cfg.camera.name, cfg.camera.depth_unit_m)
        sim = SimDepthCamera(cfg.camera, ArmModel.from_config(cfg.robot), preset("beside"))
        time.sleep(0.3)  # let the peers connect
        assert worker.vision_stale()
        pub.pub.put(b"garbage")  # refused, counted, harmless
        assert _wait(lambda: worker.stats().get("rejected_truncated", 0) == 1)  # before a frame overwrites it
        for _ in range(5):
            pub.publish(sim.render_counts(Q))
            time.sleep(0.05)
        assert _wait(lambda: worker.stats()["frames_processed"] >= 1)
        snap = worker.latest()
        assert snap is not None and snap.occupied.shape == (16, 16, 16)
        assert snap.occupied.any() and snap.min_distance_m is not None
        st = worker.stats()
        assert st["rejected_truncated"] == 1
        assert not worker.vision_stale()
        assert 0.0 <= st["frame_age_ms"] < 5000.0
        assert st["e2e_ms_p50"] >= 0.0
        # thread CPU per frame and per stage: the stages are parts of the frame
        stages = sum(st[f"cpu_{k}_ms_p50"] for k in ("map", "eq2", "bodies", "distance", "pose"))
        assert st["cpu_map_ms_p50"] > 0.0 and st["cpu_frame_ms_p50"] > 0.0 and stages <= 1.5 * st["cpu_frame_ms_p50"]
        pic = decode_picture(worker.picture() or b"")
        assert snap.occluded is not None and np.array_equal(pic.occupied, snap.occupied & ~snap.occluded)
        assert _wait(lambda: len(bodies) >= 1)
        doc = decode_bodies(bodies[-1])
        assert doc["camera"] == cfg.camera.name and doc["bodies"] is not None and "no_background" in doc["status"]
        assert st["bodies"] >= 1  # no background: the person beside *and* the room are bodies
        assert worker.vision_stale(now=time.monotonic() + cfg.perception.stale_after_ms / 1e3 + 0.1)
        pub.close()
    finally:
        worker.stop()
        bsub.undeclare()
        pub_session.close()


@pytest.mark.parametrize("source", ["sim", "file"])
def test_camera_command_publishes_frames(listener: tuple[Any, str], tmp_path: Path, source: str) -> None:
    session, ep = listener
    cfg = small_config(grid=16, width=80, cache_dir=str(tmp_path))
    cfg_file = tmp_path / "cfg.yaml"
    raw = yaml.safe_load(dump_config(cfg))
    raw["camera"]["latency_ms"] = 20.0
    cfg_file.write_text(yaml.safe_dump(raw))
    geom, cam = geometry_from_config(cfg)
    worker = PerceptionWorker(cfg, session=session, q_source=lambda: Q, index=build_index(geom, cam))
    worker.start()
    try:
        src = "sim"
        if source == "file":
            sim = SimDepthCamera(cfg.camera, ArmModel.from_config(cfg.robot), preset("beside"))
            np.save(tmp_path / "rec.npy", np.stack([sim.render_counts(Q) for _ in range(3)]))
            src = f"file:{tmp_path / 'rec.npy'}"
        proc = subprocess.run([sys.executable, "-m", "softarm", "camera", "--config", str(cfg_file), "--source", src,
                               "--scene", "beside", "--rate", "20", "--frames", "10", "--loop", "--connect", ep],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        assert _wait(lambda: worker.stats()["frames_processed"] >= 1)
        snap = worker.latest()
        assert snap is not None and snap.occupied.any()
    finally:
        worker.stop()


def test_a_frame_without_arm_state_is_not_mapped() -> None:
    """Before the first encoder sample the arm-state source has nothing: without the self-filter the arm's own
    pixels would fill the map (every cell occupied, a C-Force field from every side), so such a frame is counted
    and not swapped in — vision is not established (stale) until a frame with arm state is mapped. A worker
    without any arm-state source maps every frame, as before."""
    cfg = small_config(grid=16, width=80)
    geom, cam = geometry_from_config(cfg)
    index = build_index(geom, cam)
    sim = SimDepthCamera(cfg.camera, ArmModel.from_config(cfg.robot), Scene([wall()]))  # the arm before a wall
    q_now: list[np.ndarray | None] = [None]
    worker = PerceptionWorker(cfg, index=index, q_at=lambda _t: q_now[0])
    unit = cfg.camera.depth_unit_m
    assert worker.process(DepthFrame("cam0", 0, time.time(), unit, sim.render_counts(Q))) is None
    assert worker.latest() is None and worker.vision_stale()
    st = worker.stats()
    assert st["frames_no_arm_state"] == 1 and st["frames_processed"] == 0
    q_now[0] = Q.copy()
    snap = worker.process(DepthFrame("cam0", 1, time.time(), unit, sim.render_counts(Q)))
    assert snap is not None and worker.latest() is snap and not worker.vision_stale()
    assert worker.stats()["frames_processed"] == 1
    blind = PerceptionWorker(cfg, index=index)  # no arm-state source at all: mapped as it is
    s2 = blind.process(DepthFrame("cam0", 0, time.time(), unit, sim.render_counts(Q)))
    assert s2 is not None and blind.stats()["frames_no_arm_state"] == 0
    # why: unfiltered, the arm alone is an obstacle around its own configuration; filtered, nothing is
    assert s2.occupied[8, 8, 8] and not snap.occupied[8, 8, 8]
    assert snap.occupied.sum() < 0.5 * s2.occupied.sum()
