"""softarm record: MCAP with JSON schemas, readable after a SIGKILL mid-write, nothing lost before it."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.service.telemetry import StateSample, encode_loop, encode_state
from drivers.zenoh_session import free_tcp_port
from softarm.clients.mcap_schemas import LOOP, STATE, STATE_TYPED
from softarm.clients.recorder import McapRecorder, read_messages, recover, to_json_message

ROOT = Path(__file__).resolve().parents[1]

# a stand-in controller: publishes telemetry/state at 200 Hz (seq 1, 2, ...), telemetry/loop at 5 Hz,
# a liveliness token, and one garbage payload, reliably (congestion control BLOCK) so nothing is dropped
PUBLISHER = r"""
import sys, time, zenoh
import numpy as np
from controller.service.telemetry import StateSample, encode_state, encode_loop, keys
from drivers.zenoh_session import open_session
ep, seconds = sys.argv[1], float(sys.argv[2])
k = keys("arm1")
s = open_session(listen=[ep], connect=[])
pub = s.declare_publisher(k["state"], congestion_control=zenoh.CongestionControl.BLOCK)
lp = s.declare_publisher(k["loop"], congestion_control=zenoh.CongestionControl.BLOCK)
tok = s.liveliness().declare_token(k["alive"])
print("publishing", flush=True)
z = np.zeros(3)
t0 = time.monotonic(); seq = 0
while time.monotonic() - t0 < seconds:
    seq += 1
    pm = np.array([np.nan, 1.0, 2.0])
    pub.put(encode_state(StateSample(seq=seq, t=seq * 0.005, cycle=seq * 10, state="running", reason="",
        q=z + seq * 1e-3, qd=z, q_ref=z, q_target=z, tau_c=z, f_r=z, tau=z, tau_achieved=z, p_cmd_ag=z,
        p_cmd_ant=z, p_meas_ag=pm, p_meas_ant=pm, pt=z, stiffness_pct=z, saturated=0, policy="max",
        cforce="none", cobstacle_age_s=float("nan"), lateness_us=1.0, compute_us=2.0, overruns=0)))
    if seq % 40 == 0:
        lp.put(encode_loop(seq // 40, seq * 0.005, {"rate_hz": 500.0, "cycles": seq * 10}, {"state": "running"}))
    if seq == 100:
        s.put(k["cmd"] + "/move", b"\x00\xffnot json")
    time.sleep(0.005)
s.close()
"""


def _sample(seq: int) -> StateSample:
    z = np.zeros(3)
    return StateSample(seq=seq, t=0.1, cycle=1, state="ready", reason="", q=z, qd=z, q_ref=z, q_target=z, tau_c=z,
                       f_r=z, tau=z, tau_achieved=z, p_cmd_ag=z, p_cmd_ant=z, p_meas_ag=np.full(3, np.nan),
                       p_meas_ant=z, pt=z, stiffness_pct=z, saturated=0, policy="max", cforce="none",
                       cobstacle_age_s=math.nan, lateness_us=0.0, compute_us=0.0, overruns=0)


def _strict(data: bytes) -> Any:
    """JSON as a browser parses it: NaN/Infinity are errors."""
    return json.loads(data, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def test_schemas_cover_the_telemetry_payloads() -> None:
    state = json.loads(encode_state(_sample(1)))
    assert set(state) <= set(STATE["properties"])   # every field published has a schema entry
    assert set(STATE_TYPED) <= set(state)            # and the hand-typed ones still exist
    loop = json.loads(encode_loop(1, 0.0, {"rate_hz": 500.0}, {"state": "ready"}))
    assert set(loop) <= set(LOOP["properties"])


def test_finished_file_has_schemas_channels_and_strict_json(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    out = tmp_path / "t.mcap"
    rec = McapRecorder(out)
    for i in range(1, 51):
        rec.write("softarm/arm1/telemetry/state", encode_state(_sample(i)), log_time_ns=i * 1_000_000)
    rec.write("softarm/arm1/telemetry/loop", encode_loop(1, 0.0, {"rate_hz": 500.0}, {}), log_time_ns=60_000_000)
    rec.write("softarm/arm1/cmd/reply", b'{"v":1,"op":"stop","id":null,"ok":true,"reason":"","state":"safe_stop"}',
              log_time_ns=61_000_000)
    rec.write("softarm/arm1/cmd/move", b"\x00garbage", log_time_ns=62_000_000)
    rec.close()
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 53
        msgs = list(reader.iter_messages())
    topics = {ch.topic: (sch.name if sch else None, ch.message_encoding) for sch, ch, _ in msgs}
    assert topics == {"softarm/arm1/telemetry/state": ("softarm.telemetry.State", "json"),
                      "softarm/arm1/telemetry/loop": ("softarm.telemetry.Loop", "json"),
                      "softarm/arm1/cmd/reply": ("softarm.cmd.Reply", "json"),
                      "softarm/arm1/cmd/move#raw": ("softarm.RawPayload", "json")}
    docs = [_strict(m.data) for _, _, m in msgs]  # NaN became null: any JSON parser reads every message
    states = [d for d in docs if "seq" in d and "q" in d]
    assert [d["seq"] for d in states] == list(range(1, 51))
    assert states[0]["p_meas_ag"] == [None, None, None] and states[0]["cobstacle_age_s"] is None
    sch, _, _ = msgs[0]
    assert sch is not None and json.loads(sch.data)["title"] == "softarm.telemetry.State"


def test_raw_wrapper_keeps_the_bytes() -> None:
    import base64

    data, ok = to_json_message("softarm/arm1/cmd/move", b"[1, 2]")
    assert not ok
    doc = json.loads(data)
    assert base64.b64decode(doc["base64"]) == b"[1, 2]" and "list" in doc["why"]


@pytest.mark.realtime
def test_a_killed_recorder_leaves_a_readable_file(tmp_path: Path) -> None:
    from mcap.reader import NonSeekingReader

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "killed.mcap"
    pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, ep, "30"], env=_env(), stdout=subprocess.PIPE,
                           text=True)
    rec = None
    try:
        assert pub.stdout is not None and pub.stdout.readline().strip() == "publishing"
        rec = subprocess.Popen([sys.executable, "-m", "softarm", "record", "--out", str(out), "--connect", ep,
                                "--flush", "0.2"], env=_env(), stdout=subprocess.PIPE, text=True)
        assert rec.stdout is not None and rec.stdout.readline().startswith("record:")
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 20_000):
            time.sleep(0.1)
        time.sleep(0.3)
        rec.send_signal(signal.SIGKILL)  # mid-write: no summary, no footer, maybe half a chunk
        rec.wait(10)
    finally:
        if rec is not None and rec.poll() is None:
            rec.kill()
        pub.kill()
        pub.wait(10)
    msgs = list(read_messages(out))
    states = [_strict(d) for topic, _, d in msgs if topic.endswith("telemetry/state")]
    assert len(states) >= 100  # a couple of seconds at 200 Hz survived the kill
    seqs = [s["seq"] for s in states]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # continuous: nothing lost before the last flush
    topics = {t for t, _, _ in msgs}
    assert "softarm/arm1/alive" in topics and "softarm/arm1/telemetry/loop" in topics
    # the mcap package's own non-seeking reader reads the same messages, then meets the torn tail
    got = 0
    with open(out, "rb") as f, pytest.raises(Exception):  # noqa: B017, PT011 - EndOfFile or a bad record
        for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
            got += 1
    assert got >= len(msgs)
    # and recover() gives it back its summary and index
    fixed = tmp_path / "fixed.mcap"
    assert recover(out, fixed) == len(msgs)
    from mcap.reader import make_reader

    with open(fixed, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(msgs)


@pytest.mark.realtime
def test_record_command_writes_a_finished_file(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "rec.mcap"
    pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, ep, "30"], env=_env(), stdout=subprocess.PIPE,
                           text=True)
    try:
        assert pub.stdout is not None and pub.stdout.readline().strip() == "publishing"
        done = subprocess.run([sys.executable, "-m", "softarm", "record", "--out", str(out), "--connect", ep,
                               "--duration", "2"], env=_env(), capture_output=True, text=True, timeout=60)
    finally:
        pub.kill()
        pub.wait(10)
    assert done.returncode == 0, done.stderr
    assert "messages in" in done.stdout
    with open(out, "rb") as f:
        reader = make_reader(f)
        msgs = list(reader.iter_messages())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["softarm"]["robot"] == "arm1"
    seqs = [_strict(m.data)["seq"] for _, ch, m in msgs if ch.topic.endswith("telemetry/state")]
    assert len(seqs) >= 100 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    raw = [json.loads(m.data) for _, ch, m in msgs if ch.topic.endswith("#raw")]
    assert all(r["key"] == "softarm/arm1/cmd/move" for r in raw)


def test_depth_frames_become_foxglove_raw_images(tmp_path: Path) -> None:
    import base64

    from mcap.reader import make_reader

    from drivers.camera.wire import DepthFrame, encode_frame

    counts = (np.arange(12 * 16, dtype=np.uint16) * 7).reshape(12, 16)
    frame = DepthFrame("cam0", 5, 1_700_000_000.25, 0.001, counts)
    out = tmp_path / "depth.mcap"
    rec = McapRecorder(out)
    rec.write("softarm/arm1/camera/cam0/depth", encode_frame(frame), log_time_ns=1)
    rec.write("softarm/arm1/camera/cam0/depth", b"SADF broken", log_time_ns=2)
    rec.close()
    with open(out, "rb") as f:
        msgs = list(make_reader(f).iter_messages())
    (sch, ch, m), (sch2, ch2, _) = msgs
    assert sch is not None and sch.name == "foxglove.RawImage" and ch.metadata["depth_unit_m"] == "0.001"
    img = _strict(m.data)
    assert (img["width"], img["height"], img["encoding"], img["step"]) == (16, 12, "16UC1", 32)
    assert img["timestamp"] == {"sec": 1_700_000_000, "nsec": 250_000_000}
    assert m.publish_time == 1_700_000_000_250_000_000
    np.testing.assert_array_equal(np.frombuffer(base64.b64decode(img["data"]), "<u2").reshape(12, 16), counts)
    assert sch2 is not None and sch2.name == "softarm.RawPayload" and ch2.topic.endswith("#raw")
