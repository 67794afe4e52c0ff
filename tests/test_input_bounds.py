"""Every untrusted input is bounded before it is parsed and refused with a reason, never an exception
(issue 14, docs/security.md "Input bounds"): command payloads, the status query after an undefined
heartbeat state, configuration files, depth frames by length/header and by identity/sequence/time."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from controller.config import load_config
from controller.service.commands import (
    MAX_PAYLOAD_BYTES,
    REJECT_KINDS,
    Command,
    CommandValidator,
    Rejection,
    bounded_json,
)
from controller.service.remote import RemoteInterface, stiffness_policy_names
from drivers.camera.admission import FrameAdmission
from drivers.camera.wire import HEADER, HEADER_SIZE, MAGIC, VERSION, DepthFrame, FrameDecoder, encode_frame

BIG = "9" * 400
HUGE = "9" * 5000


def validator() -> CommandValidator:
    return CommandValidator(np.ones(3), stiffness_policy_names(), rate_hz=1000.0, burst=1000)


@pytest.mark.parametrize(("op", "payload", "kind"), [
    ("move", f'{{"q": [{BIG}, 0.2, 0.1]}}', "number"),
    ("move", f'{{"q": [{HUGE}, 0.2, 0.1]}}', "too_large"),
    ("move", f'{{"q": [0, 0, 0], "id": {BIG[:200]}}}', "number"),
    ("move", '{"q": [0, 0, 0], "id": 9007199254740993}', "id"),
    ("move", '{"q": [0, 0, 0], "id": "' + "x" * 100 + '"}', "id"),
    ("move", '{"q": ' + "[" * 300 + "]" * 300 + "}", "nesting"),
    ("move", '{"q": [[[[[0]]]], 0, 0]}', "nesting"),
    ("stiffness", f'{{"policy": "constant", "pct": {BIG}}}', "number"),
    ("stiffness", '{"policy": "constant", "pct": 1e400}', "number"),
    ("stiffness", '{"policy": "constant", "pct": NaN}', "number"),
    ("stiffness", '{"policy": "constant", "pct": -Infinity}', "number"),
    ("move", b'{"q": [0, 0, 0]} \xff', "encoding"),
    ("move", '{"q": [0, 0, 0]}'.encode("utf-16"), "encoding"),
    ("move", b"x" * (1 << 20), "too_large"),
    ("move", '{"q": [0, 0, 0], "' + "k" * 500 + '": 1}', "unknown_field"),
    ("move", "[1, 2, 3]", "not_object"),
    ("move", "{", "json"),
    ("x" * 5000, "{}", "unknown_op"),
])
def test_hostile_payloads_are_refusals_with_a_kind(op: str, payload: str | bytes, kind: str) -> None:
    v = validator()
    out = v.validate(op, payload, 0.0)
    assert isinstance(out, Rejection), out
    assert out.kind == kind, out
    assert out.kind in REJECT_KINDS
    assert len(out.reason) < 300 and len(out.op) < 40
    assert v.rejected == 1 and v.rejected_by[kind] == 1 and v.accepted == 0


def test_bounded_json_never_raises_and_keeps_valid_documents() -> None:
    assert bounded_json('{"q": [0.5, -0.2, 1e-3], "id": "a"}') == ({"q": [0.5, -0.2, 1e-3], "id": "a"}, "", "")
    assert bounded_json(None) == ({}, "", "") and bounded_json(b"  ") == ({}, "", "")
    # a string may hold brackets and escaped quotes: they are not nesting
    doc, kind, _ = bounded_json('{"id": "[[[[[[\\"[[[[["}')
    assert kind == "" and doc == {"id": '[[[[[["[[[[['}


def test_valid_commands_still_accepted() -> None:
    v = validator()
    out = v.validate("move", b'{"q": [0.5, -0.2, 0.1], "id": 12}', 0.0)
    assert isinstance(out, Command) and out.id == 12
    out = v.validate("stiffness", b'{"policy": "constant", "pct": 68}', 0.0)
    assert isinstance(out, Command) and out.args["pct"] == 68.0


# ---------------------------------------------------------------- the Zenoh face answers every refusal

class _Queue:
    def __init__(self) -> None:
        self.items: list[bytes] = []

    def put(self, b: bytes) -> None:
        self.items.append(b)

    def wake(self) -> None:
        pass


class _Service:
    def __init__(self) -> None:
        self.replies = _Queue()
        self.telemetry = _Queue()
        self.submitted: list[Any] = []

        class _S:
            class state:  # noqa: N801 - mimics State.value
                value = "ready"

        self.supervisor = _S()

    def submit(self, cmd: Any, slot: Any = None) -> None:
        self.submitted.append(cmd)
        if slot is not None:
            slot.ok, slot.reason, slot.state = True, "", "running"
            slot.event.set()

    def status(self) -> dict[str, Any]:
        raise ValueError("66 is not a valid BoardState")


class _Sample:
    def __init__(self, op: str, payload: bytes) -> None:
        self.key_expr = f"softarm/arm1/cmd/{op}"
        self.payload = zenoh.ZBytes(payload)


class _Query(_Sample):
    def __init__(self, op: str, payload: bytes) -> None:
        super().__init__(op, payload)
        self.replies: list[bytes] = []

    def reply(self, _key: Any, body: bytes, **_kw: Any) -> None:
        self.replies.append(body)


def _remote() -> tuple[RemoteInterface, _Service]:
    ri = RemoteInterface.__new__(RemoteInterface)
    svc = _Service()
    ri.service = svc  # type: ignore[assignment]
    ri.validator = validator()
    ri.keys = {"status": "softarm/arm1/status"}
    ri._json = None
    return ri, svc


@pytest.mark.parametrize("payload", [
    f'{{"q": [{BIG}, 0.2, 0.1]}}'.encode(), f'{{"q": [{HUGE}, 0.2, 0.1]}}'.encode(),
    b'{"q": ' + b"[" * 3000 + b"]" * 3000 + b"}", f'{{"policy": "constant", "pct": {BIG}}}'.encode(),
    b"{" * 1_000_000, b"\xff\xfe\x00",
])
def test_every_refused_put_is_published_and_every_get_answered(payload: bytes) -> None:
    ri, svc = _remote()
    ri._on_put(_Sample("move", payload))
    assert len(svc.replies.items) == 1
    rep = json.loads(svc.replies.items[0])
    assert rep["ok"] is False and rep["reason"]
    q = _Query("stiffness", payload)
    ri._on_query(q)
    assert len(q.replies) == 1 and json.loads(q.replies[0])["ok"] is False
    assert ri.validator.rejected == 2 and sum(ri.validator.rejected_by.values()) == 2
    assert not svc.submitted


def test_oversized_payload_is_refused_on_its_length_before_it_is_copied() -> None:
    ri, svc = _remote()

    class _Payload:
        def __len__(self) -> int:
            return MAX_PAYLOAD_BYTES + 1

        def to_bytes(self) -> bytes:
            raise AssertionError("copied an oversized payload")

    s = _Sample("move", b"")
    s.payload = _Payload()  # type: ignore[assignment]
    ri._on_put(s)
    assert ri.validator.rejected_by["too_large"] == 1
    assert "at most" in json.loads(svc.replies.items[0])["reason"]


def test_status_query_is_answered_even_when_status_fails() -> None:
    ri, _ = _remote()
    q = _Query("status", b"")
    ri._on_status(q)
    assert len(q.replies) == 1 and "error" in json.loads(q.replies[0])


def test_undefined_heartbeat_state_faults_and_status_still_answers() -> None:
    """A heartbeat with a valid CRC and NMT state 0x42: the arm faults (a board left OPERATIONAL) and
    ``status()`` names the state instead of raising (it made every other status query go unanswered)."""
    from controller.service.supervisor import State
    from drivers.can.codec import HeartbeatCodec
    from sim.runners.lockstep import LockstepRunner

    r = LockstepRunner(load_config(), record_s=2.0)
    try:
        r.start()
        r.move((0.2, 0.0, 0.0), hold_s=0.1)
        node = r.cfg.boards.valve[0].node_id
        import can

        # a valid heartbeat (right id, length, protocol version) whose device state byte is 0x42
        r.board_bus.send(can.Message(arbitration_id=HeartbeatCodec(node).can_id,
                                     data=HeartbeatCodec(node).encode(0x42, 0), is_extended_id=False))
        r.step()
        st = r.service.status()
        names = {b["state"] for b in st["boards"].values()}
        assert "UNDEFINED_0x42" in names
        assert r.service.supervisor.state == State.FAULT
        json.dumps(st)
    finally:
        r.close()


# ---------------------------------------------------------------- configuration files

def _bad_files(d: Path) -> list[Path]:
    files: dict[str, bytes] = {
        "n400": f"loop:\n  rate_hz: {BIG}\n".encode(),
        "n5000": f"loop:\n  rate_hz: {HUGE}\n".encode(),
        "n5000key": f"{HUGE}: 1\n".encode(),
        "nonutf8": b"loop:\n  rate_hz: 500 \xff\n",
        "latin1": "# caf\u00e9\nloop:\n  rate_hz: 500\n".encode("latin-1"),
        "utf16": "loop:\n  rate_hz: 500\n".encode("utf-16"),
        "utf16le": "loop:\n  rate_hz: 500\n".encode("utf-16-le"),
        "deep_flow": ("loop: " + "[" * 3000 + "]" * 3000 + "\n").encode(),
        "deep_block": ("loop:\n" + "".join("  " * i + "a:\n" for i in range(1, 400))).encode(),
        "deep_dash": ("boards:\n  valve: " + "\n".join("  " * i + "- " for i in range(400)) + "x\n").encode(),
        "safe_sum": b"boards:\n  valve:\n  - {node_id: 1, joint: 0, safe_pressure_bar: [3.9, 3.9]}\n"
                    b"  - {node_id: 2, joint: 1}\n  - {node_id: 3, joint: 2}\n",
        "robot_star": b"zenoh:\n  robot: 'arm*'\n",
        "robot_2star": b"zenoh:\n  robot: '**'\n",
        "robot_hash": b"zenoh:\n  robot: 'a#b'\n",
        "camera_star": b"camera:\n  name: 'cam*'\n",
        "ep_empty": b"zenoh:\n  connect: ['tcp/']\n",
        "ep_port": b"zenoh:\n  connect: ['tcp/127.0.0.1:99999']\n",
        "zenoh_file": b"zenoh:\n  config_file: /nonexistent/softarm/zenoh.json5\n",
        "binary": bytes(range(256)) * 4,
    }
    lol = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
    prev = "a"
    for n in "bcdefgh":
        lol += f"{n}: &{n} [" + ",".join(["*" + prev] * 9) + "]\n"
        prev = n
    files["laughs_top"] = (lol + "loop: *h\n").encode()
    files["laughs_value"] = ("loop:\n  rate_hz: &a [" + ",".join(['"lol"'] * 9) + "]\n  spin_us: [" +
                             ",".join(["*a"] * 9) + "]\n").encode()
    out = []
    for name, data in files.items():
        p = d / f"{name}.yaml"
        p.write_bytes(data)
        out.append(p)
    return out


def test_check_config_refuses_hostile_files_in_one_bounded_line(tmp_path: Path) -> None:
    for p in _bad_files(tmp_path):
        proc = subprocess.run([sys.executable, "-m", "softarm", "check-config", str(p)], capture_output=True,
                              text=True, timeout=60)
        text = proc.stdout + proc.stderr
        assert proc.returncode == 2, (p.name, text[-500:])
        assert "Traceback" not in text, (p.name, text[-2000:])
        assert max(len(line) for line in text.splitlines()) <= 600, p.name
        assert ("REFUSED" in text) or ("configuration error" in text), (p.name, text[-500:])


def test_check_config_accepts_the_shipped_configs() -> None:
    root = Path(__file__).resolve().parents[1]
    for p in [root / "config/default.yaml", *sorted((root / "config/examples").glob("*.yaml"))]:
        proc = subprocess.run([sys.executable, "-m", "softarm", "check-config", str(p)], capture_output=True,
                              text=True, timeout=60)
        assert proc.returncode == 0, (p, proc.stdout[-800:], proc.stderr[-800:])


# ---------------------------------------------------------------- depth frames

def _frame(seq: int = 1, stamp: float | None = None, camera: str = "cam0", unit: float = 0.001,
           w: int = 160, h: int = 120) -> DepthFrame:
    return DepthFrame(camera, seq, time.time() if stamp is None else stamp, unit, np.full((h, w), 1000, np.uint16))


def test_oversized_frame_refused_from_its_header_before_crc_and_copy() -> None:
    import zlib

    dec = FrameDecoder((160, 120))
    assert not dec.check_length(HEADER_SIZE + 2 * 4096 * 4096)
    assert dec.rejected["wrong_size"] == 1
    assert not dec.check_length(10) and dec.rejected["truncated"] == 1
    assert dec.check_length(HEADER_SIZE + 2 * 160 * 120)
    # a header that declares 4096x4096 with the right length for it: refused as bad_dims, CRC never computed
    head = HEADER.pack(MAGIC, VERSION, HEADER_SIZE, b"cam0", 1, time.time(), 4096, 4096, 0.001, 12345)
    calls = []
    orig = zlib.crc32
    try:
        zlib.crc32 = lambda *a: calls.append(1) or orig(*a)  # type: ignore[assignment,misc]
        assert dec.decode(head + bytes(2 * 4096 * 4096)) is None
    finally:
        zlib.crc32 = orig  # type: ignore[assignment]
    assert dec.rejected["bad_dims"] == 1 and not calls


@pytest.mark.parametrize(("frame_kw", "reason"), [
    ({"camera": "cam1"}, "camera_id"),
    ({"stamp": 0.0}, "stamp_old"),
    ({"stamp": time.time() - 3600.0}, "stamp_old"),
    ({"stamp": time.time() + 3600.0}, "stamp_future"),
    ({"stamp": 1.7e308}, "stamp_future"),
    ({"stamp": -1.7e308}, "stamp_old"),
    ({"unit": 1.0}, "depth_unit"),
])
def test_admission_refuses_foreign_stale_future_and_rescaled_frames(frame_kw: dict[str, Any], reason: str) -> None:
    counts: dict[str, int] = {}
    adm = FrameAdmission("cam0", 0.001, 1.0, 0.1, counts)
    fr = _frame(**frame_kw)
    assert not adm.admit(fr, time.time())
    assert counts == {reason: 1}


def test_admission_refuses_replays_and_allows_a_camera_restart() -> None:
    counts: dict[str, int] = {}
    adm = FrameAdmission("cam0", 0.001, 1.0, 0.1, counts)
    t = 1_800_000_000.0
    first = _frame(seq=10, stamp=t)
    assert adm.admit(first, t + 0.05)
    assert not adm.admit(first, t + 0.06)  # an exact replay
    assert not adm.admit(_frame(seq=9, stamp=t + 0.05), t + 0.07)  # an older sequence, even freshly stamped
    assert adm.admit(_frame(seq=11, stamp=t + 0.03), t + 0.08)
    assert counts == {"seq_replay": 2}
    # the driver restarts (sequence from 0) after a gap: admitted once its stamps are newer
    assert adm.admit(_frame(seq=0, stamp=t + 2.0), t + 2.05) and adm.restarts == 1
    assert not adm.admit(_frame(seq=11, stamp=t + 0.03), t + 2.06)  # the old frame replayed: refused
    # an old (high) sequence number with a fresh stamp after a gap is no restart: refused
    adm2 = FrameAdmission("cam0", 0.001, 1.0, 0.1, counts)
    assert adm2.admit(_frame(seq=5000, stamp=t), t + 0.01)
    assert not adm2.admit(_frame(seq=4000, stamp=t + 3.0), t + 3.01)
    assert adm2.admit(_frame(seq=3, stamp=t + 3.1), t + 3.11) and adm2.restarts == 1


def test_worker_counts_admission_refusals_with_the_decoder(tmp_path: Path) -> None:
    from perception_helpers import small_config

    from controller.perception.precompute import build_index, geometry_from_config
    from controller.perception.worker import PerceptionWorker

    cfg = small_config(grid=8, width=80, cache_dir=str(tmp_path))
    # the replayed frame must still be young when it comes back: on a loaded host the first frame (kernels
    # compiling) can take longer than the default 1 s age window, and the replay was then refused as old
    cfg = replace(cfg, camera=replace(cfg.camera, max_frame_age_ms=60000.0))
    geom, cam = geometry_from_config(cfg)
    w = PerceptionWorker(cfg, q_source=lambda: np.zeros(3), index=build_index(geom, cam))
    W, H = cfg.camera.width, cfg.camera.height
    good = encode_frame(_frame(seq=5, w=W, h=H))
    assert w.process(good) is not None
    assert w.process(good) is None  # replay
    assert w.process(encode_frame(_frame(seq=6, stamp=0.0, w=W, h=H))) is None
    st = w.stats()
    assert st["rejected_seq_replay"] == 1 and st["rejected_stamp_old"] == 1 and st["frames_processed"] == 1
    assert math.isfinite(st["frames_rejected"])
