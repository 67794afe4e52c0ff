"""Property-based fuzzing (Hypothesis) of every decoder and validator that sees untrusted input (issue 14):
command payloads, the bounded JSON reader, depth frames (wire + admission), CAN feedback (BoardLink.poll),
bus plausibility, configuration text and the key-expression/endpoint checks.

The properties: nothing raises; every refusal has a reason from the documented set; whatever is accepted is
within the documented limits. No example database is written (``database=None``: tests write only to
temporary directories); examples are bounded so the file stays at a few seconds.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from typing import Any

import can
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.config import ConfigError, load_config
from controller.config.load import parse_config_text
from controller.config.schema import MAX_MESSAGE_CHARS, build
from controller.config.zenoh import NAME_RE, check_endpoint, check_name
from controller.safety.bus_plausibility import BusPlausibility
from controller.service.boards_layout import layout_from_config
from controller.service.commands import MAX_NESTING, REJECT_KINDS, Command, CommandValidator, Rejection, bounded_json
from controller.service.remote import stiffness_policy_names
from controller.service.service import board_state_name
from drivers.camera.admission import ADMISSION_REASONS, FrameAdmission
from drivers.camera.wire import HEADER, HEADER_SIZE, MAGIC, REASONS, DepthFrame, decode_frame, encode_frame
from drivers.can import protocol as p
from drivers.can.link import DROP_REASONS, BoardLink

FUZZ = settings(max_examples=300, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
LIMITS = np.array([1.0, 1.0, 1.0])

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=20),
    lambda kids: st.lists(kids, max_size=5) | st.dictionaries(st.text(max_size=8), kids, max_size=5),
    max_leaves=30)
command_docs = st.fixed_dictionaries({}, optional={
    "q": st.one_of(st.lists(st.floats(-2, 2) | st.integers(-10**40, 10**40), min_size=0, max_size=4), json_values),
    "policy": st.sampled_from(sorted(stiffness_policy_names()) + ["x", ""]) | json_values,
    "pct": st.floats(-1e3, 1e3) | st.integers(-10**30, 10**30) | json_values,
    "id": st.text(max_size=80) | st.integers(-2**60, 2**60) | json_values,
    "extra": json_values,
})


def _json_text(doc: Any) -> str:
    try:
        return json.dumps(doc, allow_nan=True)
    except (ValueError, TypeError):
        return "{}"


def _check_outcome(out: Command | Rejection) -> None:
    if isinstance(out, Rejection):
        assert out.kind in REJECT_KINDS and out.reason and len(out.reason) < 400
        return
    if out.op == "move":
        q = out.args["q"]
        assert q.shape == (3,) and np.all(np.isfinite(q)) and np.all(np.abs(q) <= LIMITS)
    if out.op == "stiffness":
        assert out.args["policy"] in stiffness_policy_names()
        assert "pct" not in out.args or 1.0 <= out.args["pct"] <= 100.0
    assert out.id is None or isinstance(out.id, (str, int))


@FUZZ
@given(op=st.sampled_from(["move", "stiffness", "stop", "reset", "jump", ""]) | st.text(max_size=50),
       payload=st.binary(max_size=2048) | st.text(max_size=2048))
def test_validator_never_raises_on_arbitrary_bytes(op: str, payload: bytes | str) -> None:
    v = CommandValidator(LIMITS, stiffness_policy_names(), rate_hz=1e6, burst=10**6)
    _check_outcome(v.validate(op, payload, 0.0))
    assert v.accepted + v.rejected == 1 and sum(v.rejected_by.values()) == v.rejected


@FUZZ
@given(op=st.sampled_from(["move", "stiffness", "stop", "reset"]), doc=command_docs | json_values)
def test_validator_on_structured_documents(op: str, doc: Any) -> None:
    v = CommandValidator(LIMITS, stiffness_policy_names(), rate_hz=1e6, burst=10**6)
    _check_outcome(v.validate(op, _json_text(doc).encode(), 0.0))


@FUZZ
@given(depth=st.integers(0, 3000), wrap=st.sampled_from(["[]", "{}"]))
def test_bounded_json_refuses_deep_nesting_without_recursion(depth: int, wrap: str) -> None:
    text = (wrap[0] if wrap == "[]" else '{"a":') * depth + ("0" if wrap == "{}" else "") + wrap[1] * depth
    doc, kind, _ = bounded_json(text.encode(), max_bytes=1 << 16)
    assert (kind == "nesting") == (depth > MAX_NESTING)
    if depth <= MAX_NESTING:
        assert kind == ""


def _valid_frame(w: int, h: int, seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    return encode_frame(DepthFrame("cam0", seed, 1.7e9, 0.001, rng.integers(0, 5000, (h, w), dtype=np.uint16)))


@FUZZ
@given(buf=st.binary(max_size=4096))
def test_depth_decoder_on_arbitrary_bytes(buf: bytes) -> None:
    frame, reason = decode_frame(buf, (16, 16))
    assert (frame is None) == bool(reason) and (reason in REASONS or frame is not None)


@FUZZ
@given(seed=st.integers(0, 2**16), pos=st.integers(0, 10**6), byte=st.integers(0, 255),
       cut=st.integers(0, 600), hdr=st.tuples(st.integers(0, 2**16 - 1), st.integers(0, 2**16 - 1),
                                              st.floats(allow_nan=True, allow_infinity=True)))
def test_depth_decoder_on_mutated_frames(seed: int, pos: int, byte: int, cut: int,
                                         hdr: tuple[int, int, float]) -> None:
    good = _valid_frame(16, 16, seed)
    mutated = bytearray(good)
    i = pos % len(mutated)
    mutated[i] = byte
    for buf in (bytes(mutated), good[: len(good) - cut],
                HEADER.pack(MAGIC, 1, HEADER_SIZE, b"cam0", 1, hdr[2], hdr[0], hdr[1], 0.001, 0) + good[HEADER_SIZE:]):
        frame, reason = decode_frame(buf, (16, 16))
        if frame is None:
            assert reason in REASONS
        else:  # accepted: exactly the expected size and a payload whose CRC matches
            assert frame.counts.shape == (16, 16) and math.isfinite(frame.stamp) and frame.depth_unit_m > 0
            assert zlib.crc32(buf[HEADER_SIZE:]) == struct.unpack_from("<I", buf, HEADER_SIZE - 4)[0]


@FUZZ
@given(frames=st.lists(st.tuples(st.sampled_from(["cam0", "cam1", ""]), st.integers(0, 2**64 - 1),
                                 st.floats(allow_nan=True, allow_infinity=True),
                                 st.sampled_from([0.001, 0.00101, 1.0, 1e-5]), st.floats(0.0, 5.0)),
                       max_size=30))
def test_admission_only_lets_fresh_increasing_frames_through(
        frames: list[tuple[str, int, float, float, float]]) -> None:
    counts: dict[str, int] = {}
    adm = FrameAdmission("cam0", 0.001, 1.0, 0.1, counts)
    now = 1.8e9
    last_seq = None
    for cam, seq, dstamp, unit, dt in frames:
        now += dt
        stamp = now - dstamp if math.isfinite(dstamp) else dstamp
        fr = DepthFrame(cam, seq, stamp, unit, np.zeros((1, 1), np.uint16))
        restarts = adm.restarts
        if adm.admit(fr, now):
            assert cam == "cam0" and abs(unit - 0.001) <= 1e-5 and -0.1 <= now - stamp <= 1.0
            assert last_seq is None or seq > last_seq or adm.restarts == restarts + 1
            last_seq = seq
    assert set(counts) <= set(ADMISSION_REASONS)


class _ListBus(can.BusABC):
    def __init__(self) -> None:
        self.rx: list[can.Message] = []
        super().__init__(channel="list")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.rx.pop(0) if self.rx else None), False


LAYOUT = layout_from_config(load_config())
BOARD_IDS = sorted({p.FEEDBACK_BASE + v.node_id for v in LAYOUT.valve} | {p.FEEDBACK_BASE + LAYOUT.encoder_node_id}
                   | {p.HEARTBEAT_BASE + n for n in LAYOUT.node_ids} | {p.EMCY_BASE + n for n in LAYOUT.node_ids})


@FUZZ
@given(msgs=st.lists(st.tuples(st.sampled_from(BOARD_IDS) | st.integers(0, 0x7FF), st.binary(max_size=8),
                               st.booleans(), st.floats(0.0, 0.5)), max_size=60))
def test_boardlink_poll_never_raises_and_keeps_readings_in_range(msgs: list[tuple[int, bytes, bool, float]]) -> None:
    bus = _ListBus()
    link = BoardLink(bus, LAYOUT)
    now = 0.0
    for cid, data, err, dt in msgs:
        bus.rx.append(can.Message(arbitration_id=cid, data=data, is_extended_id=False, is_error_frame=err))
        now += dt
        link.send_sync(now)
        link.poll(now)
        enc = link.encoder
        if enc is not None:
            assert all(not math.isfinite(x) or abs(x) <= p.Q_MAX + 1e-9 for x in enc.q)
        for pr in link.pressure:
            if pr is not None:
                assert p.P_MEAS_MIN - 1e-9 <= pr.p_ag_bar <= p.P_MEAS_MAX + 1e-9
    assert all(k in link.counters for k in DROP_REASONS)
    for b in link.boards.values():
        assert isinstance(board_state_name(b.state), (str, type(None)))


@FUZZ
@given(state=st.integers(0, 255))
def test_every_state_byte_has_a_name(state: int) -> None:
    name = board_state_name(state)
    assert isinstance(name, str) and name


@FUZZ
@given(steps=st.lists(st.tuples(st.lists(st.floats(-3.3, 3.3), min_size=3, max_size=3), st.floats(1e-4, 0.5),
                                st.integers(0, 7)), min_size=1, max_size=40))
def test_bus_plausibility_flags_exactly_the_impossible_steps(steps: list[tuple[list[float], float, int]]) -> None:
    vmax = [20.0, 25.0, 50.0]
    c = BusPlausibility(vmax, 0.002, (-0.5, 6.0), p.STATUS_SENSOR_FAULT)

    class R:
        def __init__(self, q: list[float], t: float, s: int) -> None:
            self.q, self.rx_time, self.status, self.sample_time = tuple(q), t, s, t

    t, last = 0.0, None
    for q, dt, status in steps:
        t += dt
        why = c.encoder(R(q, t, status))
        if status & p.STATUS_SENSOR_FAULT:
            assert "sensor fault" in why
        elif last is not None:
            d = max(dt, 0.002)
            over = any(abs(a - b) > v * d + 2e-3 for a, b, v in zip(q, last, vmax, strict=True))
            assert bool(why) == over, (why, q, last, dt)
        else:
            assert why == ""
        last = q


@FUZZ
@given(data=st.binary(max_size=3000) | st.text(max_size=3000).map(lambda s: s.encode("utf-8", "surrogatepass")))
def test_config_text_is_either_data_or_one_bounded_config_error(data: bytes) -> None:
    try:
        raw = parse_config_text(data, "fuzz.yaml")
    except ConfigError as exc:
        assert len(str(exc)) <= MAX_MESSAGE_CHARS + 60
        return
    try:
        from controller.config import Config

        build(Config, raw)
    except ConfigError as exc:
        assert len(str(exc)) <= MAX_MESSAGE_CHARS + 60


yaml_docs = st.recursive(st.none() | st.booleans() | st.integers(-10**500, 10**500) | st.floats()
                         | st.text(max_size=30),
                         lambda k: st.lists(k, max_size=4) | st.dictionaries(st.text(max_size=12), k, max_size=4),
                         max_leaves=25)
sections = st.sampled_from(["loop", "zenoh", "camera", "boards", "pressure", "robot", "bus", "control", "cforce"])


@FUZZ
@given(section=sections, value=yaml_docs)
def test_config_build_refuses_with_a_bounded_message(section: str, value: Any) -> None:
    from controller.config import Config

    try:
        build(Config, {section: value})
    except ConfigError as exc:
        assert len(str(exc)) <= MAX_MESSAGE_CHARS + 60


@FUZZ
@given(name=st.text(max_size=70))
def test_key_expression_names(name: str) -> None:
    try:
        check_name("robot", name)
    except ConfigError:
        assert not NAME_RE.fullmatch(name)
        return
    assert not set(name) & set("*$/#? \t\n") and name


@FUZZ
@given(ep=st.text(max_size=60) | st.builds(lambda pr, h, port: f"{pr}/{h}:{port}",
                                            st.sampled_from(["tcp", "udp", "tls", "xyz", ""]),
                                            st.sampled_from(["127.0.0.1", "[::1]", "", "a b", "robot-pc.example"]),
                                            st.integers(-5, 10**6)))
def test_endpoints(ep: str) -> None:
    try:
        check_endpoint(ep, listen=False)
    except ConfigError:
        return
    proto, rest = ep.split("/", 1)
    assert proto in ("tcp", "udp", "tls", "quic", "ws") and 1 <= int(rest.rsplit(":", 1)[1]) <= 65535

