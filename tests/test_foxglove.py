"""The Foxglove view: the converter (softarm/clients/foxglove_topics.py), the live bridge tested end to end by a
WebSocket client speaking the Foxglove WebSocket protocol (subscribe, receive, decode), the shipped layout,
and the same topics in ``softarm record``'s MCAP."""

from __future__ import annotations

import base64
import json
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.config import load_config
from controller.control.arm_model import ArmModel
from controller.perception.cobstacle import CObstacleSnapshot, grid_axes
from controller.perception.picture import encode_picture
from drivers.camera.wire import DepthFrame, encode_frame
from drivers.zenoh_session import free_tcp_port, open_session
from softarm.clients.foxglove_topics import POINTS, SAFETY, SCENE, SLICE, SUPERVISOR, TF, FoxgloveTopics

CFG = load_config()
ROOT = "softarm/arm1"
Q = [0.3, -0.2, 0.4]


def _state(**kw: Any) -> bytes:
    doc: dict[str, Any] = {"v": 1, "seq": 1, "t": 1.0, "state": "running", "reason": "move", "q": Q,
                           "q_ref": [0.35, -0.1, 0.4], "f_r": [0.0, 3.0, 4.0], "stiffness_pct": [80.0, 60.0, 90.0],
                           "vision_stale": False, "min_distance_m": 0.21}
    doc.update(kw)
    return json.dumps({k: v for k, v in doc.items() if v is not None}).encode()


def _by_topic(msgs: list[tuple[str, dict[str, Any], dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    return {t: m for t, _, m in msgs}


def _picture(grid: int = 16) -> tuple[bytes, np.ndarray]:
    occ = np.zeros((grid, grid, grid), dtype=bool)
    occ[: grid // 2, grid // 2:, :] = True  # q1 negative, q2 positive: occupied
    axes = grid_axes(CFG.robot.joint_limit_rad, grid)
    snap = CObstacleSnapshot(occ, axes, 0.0, seq=7, occluded=np.zeros_like(occ), min_distance_m=0.2)
    return encode_picture(snap, time.time()), occ


def test_state_becomes_scene_safety_and_log() -> None:
    conv = FoxgloveTopics(CFG)
    msgs = conv.feed(f"{ROOT}/telemetry/state", _state(separation_m=0.3, approach_speed_mps=0.1), 1_000)
    got = _by_topic(msgs)
    assert {SCENE, SAFETY, SUPERVISOR, TF} <= set(got)
    ents = {e["id"]: e for e in got[SCENE]["entities"]}
    arm = ArmModel.from_config(CFG.robot)
    centres = arm.link_centres(np.array(Q))
    for cyl, c in zip(ents["arm"]["cylinders"], centres, strict=True):  # capsules at the measured q
        p = cyl["pose"]["position"]
        assert abs(p["x"] - c[0]) < 1e-9 and abs(p["y"] - c[1]) < 1e-9
    assert len(ents["arm"]["cylinders"]) == 3 and len(ents["reference"]["cylinders"]) == 3
    assert ents["reference"]["cylinders"][0]["color"]["a"] < 0.5 < ents["arm"]["cylinders"][0]["color"]["a"]
    # a cylinder's axis (+z turned by its quaternion) lies along its link
    p = arm.joint_positions(np.array(Q))
    o = ents["arm"]["cylinders"][1]["pose"]["orientation"]
    x, y, z, w = o["x"], o["y"], o["z"], o["w"]
    axis = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    d = (p[2] - p[1]) / np.linalg.norm(p[2] - p[1])
    assert np.allclose(axis, [d[0], d[1], 0.0], atol=1e-9)
    s = got[SAFETY]
    assert s["f_r_norm_nm"] == pytest.approx(5.0) and s["stiffness_min_pct"] == 60.0
    assert s["separation_m"] == 0.3 and s["approach_speed_mps"] == 0.1  # fields it does not know pass through
    assert "supervisor running: move" in got[SUPERVISOR]["message"]
    # the same state again: no new log line; a change of state: one, at WARNING for a safe stop
    assert SUPERVISOR not in _by_topic(conv.feed(f"{ROOT}/telemetry/state", _state(), 2_000))
    log = _by_topic(conv.feed(f"{ROOT}/telemetry/state", _state(state="safe_stop", reason="stop"), 3_000))[SUPERVISOR]
    assert log["level"] == 3 and "safe_stop" in log["message"]
    contact = _by_topic(conv.feed(f"{ROOT}/telemetry/state", _state(state="safe_stop", reason="stop",
                                                                     contact_event="hand"), 4_000))[SUPERVISOR]
    assert "contact_event" in contact["message"] and contact["level"] == 3


def test_missing_fields_and_garbage_are_tolerated() -> None:
    conv = FoxgloveTopics(CFG)
    got = _by_topic(conv.feed(f"{ROOT}/telemetry/state", json.dumps({"v": 1, "state": "init"}).encode(), 1))
    assert SCENE not in got and got[SAFETY]["state"] == "init"  # no q: no scene, the rest still comes
    assert conv.feed(f"{ROOT}/telemetry/state", b"{not json", 2) == []
    assert conv.feed(f"{ROOT}/telemetry/state", _state(q=[0.1, None, 0.2]), 3)  # a null joint: no scene
    assert conv.feed(f"{ROOT}/perception/occupancy", b"junk", 4) == []
    assert conv.feed(f"{ROOT}/camera/cam0/depth", b"junk", 5) == []
    assert conv.skipped == 3


def test_cobstacle_slice_image() -> None:
    conv = FoxgloveTopics(CFG)
    conv.feed(f"{ROOT}/telemetry/state", _state(), 1)
    payload, occ = _picture(16)
    img = _by_topic(conv.feed(f"{ROOT}/perception/occupancy", payload, 2))[SLICE]
    assert img["encoding"] == "rgb8" and img["width"] == img["height"] == 16 * 8
    px = np.frombuffer(base64.b64decode(img["data"]), dtype=np.uint8).reshape(img["height"], img["width"], 3)
    cells = px[4::8, 4::8][::-1]  # back to (q1 index, q2 index), q1 upwards in the image
    red = (cells == (220, 40, 40)).all(axis=-1)
    marked = (cells == (40, 220, 230)).all(axis=-1) | (cells == (60, 220, 90)).all(axis=-1)
    assert np.array_equal(red | (marked & occ[:, :, 0]), occ[:, :, 0] | (red & marked))
    assert red.sum() >= occ[:, :, 0].sum() - 2  # all occupied cells but at most the two marks
    lim = np.asarray(CFG.robot.joint_limit_rad)
    i, j = (int((Q[k] + lim[k]) / (2 * lim[k]) * 16) for k in range(2))
    assert (cells[i, j] == (40, 220, 230)).all()  # the current q, in cyan


def test_depth_frame_becomes_points_near_the_arm() -> None:
    cam = CFG.camera
    counts = np.full((cam.height, cam.width), 1000, dtype=np.uint16)  # a wall 1 m away (unit 1 mm)
    counts[:, : cam.width // 4] = 0  # invalid pixels are no points
    frame = DepthFrame(cam.name, 3, time.time(), 0.001, counts)
    conv = FoxgloveTopics(CFG, max_points=500)
    pc = _by_topic(conv.feed(f"{ROOT}/camera/{cam.name}/depth", encode_frame(frame), 1))[POINTS]
    pts = np.frombuffer(base64.b64decode(pc["data"]), dtype="<f4").reshape(-1, 4)
    assert 0 < len(pts) <= 500 and pc["point_stride"] == 16
    from controller.perception.camera_model import PinholeCamera

    u, v, z = PinholeCamera.from_config(cam).project(pts[:, :3].astype(float))
    assert np.allclose(z, 1.0, atol=1e-4) and (u >= cam.width // 4 - 1).all()
    assert np.allclose(pts[:, 3], np.linalg.norm(pts[:, :2] - np.asarray(CFG.robot.base_xy_m), axis=1), atol=1e-4)


# ------------------------------------------------------------------ live: Zenoh → bridge → WebSocket client

class FoxgloveWsClient:
    """A minimal client of the Foxglove WebSocket protocol: serverInfo, advertise, subscribe, binary
    messageData (opcode 1, u32 subscription id, u64 timestamp, payload)."""

    def __init__(self, url: str) -> None:
        from websockets.sync.client import connect

        self.ws = connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=10)  # type: ignore[list-item]
        self.ws.__enter__()  # websockets wants the connection used as a context manager
        self.channels: dict[str, dict[str, Any]] = {}
        self.sub_topic: dict[int, str] = {}
        self.server_info: dict[str, Any] | None = None

    def _handle_text(self, text: str) -> None:
        doc = json.loads(text)
        if doc["op"] == "serverInfo":
            self.server_info = doc
        elif doc["op"] == "advertise":
            for ch in doc["channels"]:
                self.channels[ch["topic"]] = ch

    def subscribe(self, topics: set[str], timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not topics <= set(self.channels) and time.monotonic() < deadline:
            msg = self.ws.recv(timeout=max(0.01, deadline - time.monotonic()))
            if isinstance(msg, str):
                self._handle_text(msg)
        missing = topics - set(self.channels)
        assert not missing, f"never advertised: {missing} (got {sorted(self.channels)})"
        subs = []
        for i, t in enumerate(sorted(topics), start=1):
            self.sub_topic[i] = t
            subs.append({"id": i, "channelId": self.channels[t]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def receive(self, want: set[str], timeout: float) -> dict[str, list[dict[str, Any]]]:
        got: dict[str, list[dict[str, Any]]] = {}
        deadline = time.monotonic() + timeout
        while not want <= set(got) and time.monotonic() < deadline:
            try:
                msg = self.ws.recv(timeout=max(0.01, deadline - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(msg, str):
                self._handle_text(msg)
                continue
            op, sub, _ts = struct.unpack_from("<BIQ", msg, 0)
            if op == 1 and sub in self.sub_topic:
                topic = self.sub_topic[sub]
                assert self.channels[topic]["encoding"] == "json"
                got.setdefault(topic, []).append(json.loads(msg[13:]))
        return got

    def close(self) -> None:
        self.ws.close()


def test_bridge_serves_foxglove_websocket_clients() -> None:
    pytest.importorskip("foxglove")
    pytest.importorskip("websockets")
    from softarm.clients.foxglove import FoxgloveBridge

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    pub_session = open_session(listen=[ep], connect=[])
    stop = threading.Event()
    pic, _ = _picture(16)

    def publish() -> None:
        n = 0
        while not stop.is_set():
            pub_session.put(f"{ROOT}/telemetry/state", _state(seq=n, separation_m=0.25 + 0.001 * n))
            if n % 10 == 0:
                pub_session.put(f"{ROOT}/perception/occupancy", pic)
                pub_session.put(f"{ROOT}/telemetry/sim_truth", json.dumps({
                    "bodies": [{"region": "hand", "kind": "circle", "pos": [0.6, 0.5], "radius": 0.045}],
                    "clearance_m": 0.3, "force_peak_n": {"hand": 0.0}}).encode())
            n += 1
            time.sleep(0.02)

    pth = threading.Thread(target=publish, daemon=True)
    pth.start()
    session = open_session(connect=[ep])
    bridge = FoxgloveBridge(session, CFG, port=0)
    running = threading.Event()
    running.set()

    def pump() -> None:
        while running.is_set():
            bridge.pump(0.05)

    th = threading.Thread(target=pump, daemon=True)
    th.start()
    client = None
    try:
        assert bridge.url.startswith("ws://127.0.0.1:")  # loopback by default
        client = FoxgloveWsClient(bridge.url)
        want = {SCENE, SAFETY, SLICE, SUPERVISOR, f"{ROOT}/telemetry/state"}
        client.subscribe(want - {SUPERVISOR}, timeout=20)
        assert client.channels[SCENE]["schemaName"] == "foxglove.SceneUpdate"
        assert client.channels[SLICE]["schemaName"] == "foxglove.RawImage"
        assert client.channels[f"{ROOT}/telemetry/state"]["schemaName"] == "softarm.telemetry.State"
        got = client.receive(want - {SUPERVISOR}, timeout=20)
        assert want - {SUPERVISOR} <= set(got), f"received only {sorted(got)}; served {dict(bridge.counts)}"
        deadline = time.monotonic() + 10  # the demo-style truth comes at a fifth of the rate: wait for its bodies
        while time.monotonic() < deadline and not any(e["id"] == "bodies" and e["spheres"]
                                                      for e in got[SCENE][-1]["entities"]):
            got[SCENE] += client.receive({SCENE}, timeout=1).get(SCENE, [])
        got[SAFETY] += client.receive({SAFETY}, timeout=5).get(SAFETY, [])  # one that knows the truth too
    finally:
        if client is not None:
            client.close()
        running.clear()
        th.join(5)
        stop.set()
        pth.join(5)
        bridge.close()
        session.close()
        pub_session.close()
    assert client is not None and client.server_info is not None
    scene = got[SCENE][-1]
    ids = {e["id"]: e for e in scene["entities"]}
    assert len(ids["arm"]["cylinders"]) == 3 and len(ids["bodies"]["spheres"]) == 1
    assert got[SAFETY][-1]["separation_m"] > 0.25 and got[SAFETY][-1]["truth_clearance_m"] == 0.3
    assert got[f"{ROOT}/telemetry/state"][-1]["q"] == Q
    assert got[SLICE][-1]["width"] == 128
    assert bridge.counts[SUPERVISOR] >= 1


# ------------------------------------------------------------------ layout and recording

def test_shipped_layout_is_current_and_names_produced_topics() -> None:
    pytest.importorskip("foxglove")
    from softarm.clients.foxglove_layout import SHIPPED, layout_json, topics_in

    assert SHIPPED.read_text() == layout_json(), "regenerate: softarm foxglove --write-layout " + str(SHIPPED)
    topics = topics_in(json.loads(SHIPPED.read_text()))
    assert topics == {SCENE, POINTS, SLICE, SUPERVISOR, SAFETY}
    state = _state(separation_m=0.2, approach_mps=0.1, dynamic_distance_m=0.2, bodies=1)  # docs/telemetry.md
    safety = _by_topic(FoxgloveTopics(CFG).feed(f"{ROOT}/telemetry/state", state, 1))[SAFETY]
    paths = [p for p in SHIPPED.read_text().split('"') if p.startswith(SAFETY + ".")]
    for p in paths:  # every plotted field exists in the safety message (truth_* only with a demo's truth)
        field = p.split(".", 1)[1].split("[")[0]
        assert field in safety or field.startswith("truth_"), field


def test_record_writes_the_same_foxglove_topics(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    from softarm.clients.recorder import McapRecorder, ZenohCapture

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    pub_session = open_session(listen=[ep], connect=[])
    session = open_session(connect=[ep])
    out = tmp_path / "r.mcap"
    rec = McapRecorder(out)
    cap = ZenohCapture(session, "arm1", rec, topics=FoxgloveTopics(CFG))
    time.sleep(0.5)
    pic, _ = _picture(8)
    try:
        for n in range(20):
            pub_session.put(f"{ROOT}/telemetry/state", _state(seq=n))
            time.sleep(0.01)
        pub_session.put(f"{ROOT}/perception/occupancy", pic)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and rec.counts[SLICE] < 1:
            cap.pump(0.1)
    finally:
        cap.close()
        rec.close()
        session.close()
        pub_session.close()
    with open(out, "rb") as f:
        reader = make_reader(f)
        schemas = {ch.topic: sch.name for sch, ch, _ in reader.iter_messages()}
    from softarm.clients.foxglove_topics import SCHEMAS

    for topic in (SCENE, SAFETY, SLICE, SUPERVISOR, TF):
        assert schemas[topic] == SCHEMAS[topic]["title"]  # what the live bridge advertises
    assert schemas[f"{ROOT}/telemetry/state"] == "softarm.telemetry.State"
