"""The perception worker plugged into the service: C-Force preparation on the worker's side, telemetry of the
perception figures, and ``softarm monitor`` showing them with the C-obstacle picture."""

from __future__ import annotations

import json
import threading
import time
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from perception_helpers import small_config

from controller.cforce import make_cforce, moving
from controller.control.arm_model import ArmModel
from controller.perception.precompute import build_index, geometry_from_config
from controller.perception.vision import service_worker
from controller.service.remote import RemoteInterface
from controller.service.telemetry import decode, encode_state
from drivers.camera.wire import DepthFrame
from drivers.zenoh_session import free_tcp_port, open_session
from sim.runners.lockstep import LockstepRunner
from sim.scene.camera import SimDepthCamera
from sim.scene.shapes import preset
from softarm.cli import main
from softarm.commands.monitor import render

Q = np.array([0.0, 0.0, 0.0])


def _frame(cam: SimDepthCamera, seq: int, unit: float) -> DepthFrame:
    return DepthFrame("cam0", seq, time.time(), unit, cam.render_counts(Q))


@pytest.fixture(scope="module")
def rig() -> Any:
    cfg = small_config(grid=16, width=80)
    cfg = replace(cfg, cforce=replace(cfg.cforce, method="cog"))
    geom, cam = geometry_from_config(cfg)
    return cfg, build_index(geom, cam), SimDepthCamera(cfg.camera, ArmModel.from_config(cfg.robot), preset("beside"))


def test_prepare_runs_on_the_worker_side(rig: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg, index, cam = rig
    calls = {"n": 0}
    real = moving.analyse

    def counting(*a: Any, **k: Any) -> Any:
        calls["n"] += 1
        return real(*a, **k)

    monkeypatch.setattr(moving, "analyse", counting)
    r = LockstepRunner(cfg, record_s=3.0, cforce=make_cforce(cfg.cforce, cells_per_axis=cfg.perception.grid))
    svc = r.service
    worker = service_worker(cfg, svc, None, publish_picture=False, index=index)
    svc.perception = worker
    try:
        r.start()
        assert worker.latest() is None
        snap = worker.process(_frame(cam, 1, cfg.camera.depth_unit_m))
        assert snap is not None and worker.latest() is snap and calls["n"] == 1  # labelled by the worker
        svc.move_to((0.2, 0.1, 0.0))
        r.run(0.3)
        assert calls["n"] == 1  # ... and never again in the loop
        worker.process(_frame(cam, 2, cfg.camera.depth_unit_m))
        r.run(0.1)
        assert calls["n"] == 2
        doc = decode(encode_state(svc.telemetry.drain()[-1]))
        assert doc["cforce"] == "cog" and doc["occupied_cells"] == int(worker.latest().occupied.sum())  # type: ignore[union-attr]
        assert doc["occluded_cells"] is not None and doc["perception_update_ms"] > 0.0
        assert doc["min_distance_m"] is not None and doc["perception_e2e_ms"] is not None
        assert len(doc["f_r"]) == 3
        assert svc.status()["vision"]["perception"]["frames_processed"] == 2
    finally:
        r.close()


def test_monitor_shows_perception_and_picture(rig: Any, capsys: pytest.CaptureFixture[str]) -> None:
    cfg, index, cam = rig
    cfg = replace(cfg, perception=replace(cfg.perception, monitor_rate_hz=20.0))
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    session = open_session(listen=[ep], connect=[])
    r = LockstepRunner(cfg, record_s=30.0)
    svc = r.service
    svc.cforce = make_cforce(cfg.cforce, cells_per_axis=cfg.perception.grid)
    worker = service_worker(cfg, svc, session, publish_picture=True, index=index)
    svc.perception = worker
    worker.start()
    remote = RemoteInterface(svc, session, loop_period_s=0.2)
    stop = threading.Event()

    def drive() -> None:
        seq = 0
        while not stop.is_set():
            seq += 1
            worker.process(_frame(cam, seq, cfg.camera.depth_unit_m))
            r.run(0.02)
            time.sleep(0.02)

    th = threading.Thread(target=drive, daemon=True)
    th.start()
    try:
        assert main(["monitor", "--json", "--count", "30", "--connect", ep, "--timeout", "20"]) == 0
    finally:
        stop.set()
        th.join(5)
        remote.close()
        worker.stop()
        session.close()
        r.close()
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    pics = [d for d in lines if d["key"].endswith("perception/occupancy")]
    states = [d for d in lines if d["key"].endswith("telemetry/state") and d["occupied_cells"] is not None]
    assert pics and pics[-1]["grid"] == [16, 16, 16] and pics[-1]["occupied_cells"] > 0
    assert states and states[-1]["occupied_cells"] > 0
    from softarm.commands.monitor import picture_summary

    pic = picture_summary(worker.picture() or b"")
    view = render(states[-1], None, None, {"state": 1, "loop": 0, "reply": 0}, pic)
    assert "min distance" in view and "occupied" in view and "F_R (Nm)" in view
    assert sum(row.count("#") for row in pic["rows"]) > 0 and "#" in view


def test_run_service_starts_the_worker_when_enabled(rig: Any) -> None:
    from controller.service.realtime import run_service
    from drivers.camera.publisher import DepthPublisher
    from drivers.can import open_bus

    cfg, _index, cam = rig
    cfg = replace(cfg, perception=replace(cfg.perception, enabled=True))
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    session = open_session(listen=[ep], connect=[])
    bus = open_bus("virtual", f"svc-perception-{time.monotonic_ns()}", cfg.bus.bitrate)
    pub_session = open_session(connect=[ep])
    pub = DepthPublisher(pub_session, cfg.zenoh.robot, cfg.camera.name, cfg.camera.depth_unit_m)
    seen: dict[str, Any] = {}

    def started(svc: Any) -> None:
        seen["svc"] = svc

        def feed() -> None:
            time.sleep(0.3)
            for _ in range(10):
                pub.publish(cam.render_counts(Q))
                time.sleep(0.05)

        threading.Thread(target=feed, daemon=True).start()

    try:
        status = run_service(cfg, duration=2.0, bus=bus, session=session, on_started=started)
    finally:
        pub.close()
        pub_session.close()
        session.close()
        bus.shutdown()
    svc = seen["svc"]
    assert svc.cforce.name == "cog" and svc.perception is not None
    # no boards on this bus, so no encoder sample and no arm state: the worker receives the frames but maps
    # none (the arm's own pixels would fill the map); vision is not established (test_perception_worker.py
    # has a frame mapped once there is arm state)
    per = status["vision"]["perception"]
    assert status["vision"]["attached"] and per["frames_received"] >= 1
    assert per["frames_no_arm_state"] >= 1 and per["frames_processed"] == 0
    assert svc.perception.latest() is None and status["vision"]["stale"]


def test_joint_state_at_returns_the_q_of_the_cycle_at_or_before_a_time() -> None:
    """Perception self-filters at a frame's capture time: the service keeps ~1 s of (t, q) history."""
    import can

    from controller.config import Config
    from controller.service.service import ControllerService

    bus = can.Bus(interface="virtual", channel="q-history-test")
    try:
        svc = ControllerService(Config(), bus)
        # before the first encoder sample there is no arm state: cycles write no history, the answer is None
        for k in range(3):
            svc.cycle(-0.01 + k * 0.002)
        assert svc.joint_state_at(5.0) is None and svc.q_history.at(5.0) is None
        svc.estimator.update(np.zeros(3), -0.004)
        np.testing.assert_array_equal(svc.joint_state_at(5.0), svc.joint_state())  # no history yet: q now
        for k in range(20):
            svc.estimator.q[:] = [0.01 * k, -0.02 * k, 0.0]
            svc.cycle(k * 0.002)
        np.testing.assert_allclose(svc.joint_state_at(0.0101), [0.05, -0.10, 0.0])  # cycle 5 at t = 0.010
        np.testing.assert_allclose(svc.joint_state_at(-1.0), [0.0, 0.0, 0.0])  # older than history: oldest
        np.testing.assert_allclose(svc.joint_state_at(9.0), [0.19, -0.38, 0.0])  # newest
    finally:
        bus.shutdown()
