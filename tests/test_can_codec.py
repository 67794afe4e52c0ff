"""The struct codecs agree bit for bit with cantools reading config/softarm.dbc, for every message."""

from __future__ import annotations

import math
import random
from pathlib import Path
from typing import Any

import cantools
import pytest

from drivers.can import protocol as p
from drivers.can.codec import codecs_for
from drivers.can.e2e import crc8_h2f, crc8_j1850, crc_ok, frame_crc, id_seed, is_protocol1

ROOT = Path(__file__).resolve().parents[1]
DB = cantools.database.load_file(ROOT / "config" / "softarm.dbc")
CODECS = codecs_for((1, 2, 3), 10)
MESSAGES = sorted(DB.messages, key=lambda m: m.frame_id)
COUNTERS = {"Counter": 256}
SYNC_SIGNALS = ("SYNC_Counter", "Sync_echo")  # 1..240, saturating


def _clamp(sig: Any, value: float) -> float | str:
    if sig.name in COUNTERS:
        return int(value) % COUNTERS[sig.name]
    if sig.name in SYNC_SIGNALS:
        return min(max(int(value), 1), 240)
    if isinstance(value, float) and math.isnan(value):
        # NaN is "no value": the signal's fault value where the DBC names one (encoder angles), else 0
        return "SENSOR_FAULT" if sig.choices and "SENSOR_FAULT" in map(str, sig.choices.values()) else 0.0
    return min(max(value, sig.minimum), sig.maximum)


def _cases(msg: Any, rng: random.Random) -> list[dict[str, float]]:
    """In-range extremes, zero, random values, and values beyond both limits of every signal."""
    sigs = [s for s in msg.signals if s.name != "CRC"]
    out: list[dict[str, float]] = []
    out.append({s.name: s.minimum for s in sigs})
    out.append({s.name: s.maximum for s in sigs})
    out.append({s.name: 0 for s in sigs})
    for _ in range(30):
        case: dict[str, float] = {}
        for s in sigs:
            if s.scale == 1:
                case[s.name] = rng.randint(int(s.minimum), int(s.maximum))
            else:
                case[s.name] = rng.uniform(s.minimum, s.maximum)
        out.append(case)
    out.append({s.name: (s.maximum + 1 if s.scale == 1 else s.maximum * 3 + 0.1) for s in sigs})
    out.append({s.name: (s.minimum - 1 if s.scale == 1 else -abs(s.minimum) * 3 - 7.0) for s in sigs})
    out.append({s.name: (1e9 if s.scale != 1 else 10**6) for s in sigs})
    out.append({s.name: (float("nan") if s.scale != 1 else 0) for s in sigs})
    return out


def test_every_dbc_message_has_a_codec_and_vice_versa() -> None:
    assert {m.frame_id for m in MESSAGES} == set(CODECS)
    for m in MESSAGES:
        c = CODECS[m.frame_id]
        assert (c.name, c.dlc) == (m.name, m.length), m.name
        assert not m.is_extended_frame


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: m.name)
def test_encode_matches_cantools_including_limits_and_saturation(msg: Any) -> None:
    codec = CODECS[msg.frame_id]
    rng = random.Random(msg.frame_id)
    has_crc = any(s.name == "CRC" for s in msg.signals)
    for case in _cases(msg, rng):
        ours = bytes(codec.encode_signals(case))
        expected = {s.name: _clamp(s, case[s.name]) for s in msg.signals if s.name != "CRC"}
        pos = getattr(codec, "crc_pos", 0)
        if has_crc:
            expected["CRC"] = ours[pos]
        theirs = DB.encode_message(msg.frame_id, expected, strict=True)
        assert ours == theirs, (msg.name, case)
        if has_crc:
            assert crc_ok(codec.seed, ours, pos)  # type: ignore[union-attr]
            assert codec.seed == id_seed(msg.frame_id, msg.length)  # type: ignore[union-attr]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: m.name)
def test_decode_matches_cantools_on_random_and_extreme_payloads(msg: Any) -> None:
    codec = CODECS[msg.frame_id]
    rng = random.Random(1000 + msg.frame_id)
    payloads = [bytes(msg.length), b"\xff" * msg.length, bytes([0x00, 0x00] + [0x80, 0x00] * 3)[: msg.length],
                bytes([0xFF, 0xFF] + [0x7F, 0xFF] * 3)[: msg.length]]
    payloads += [bytes(rng.randrange(256) for _ in range(msg.length)) for _ in range(200)]
    for data in payloads:
        theirs = DB.decode_message(msg.frame_id, data, decode_choices=False)
        ours = codec.decode_signals(data)
        assert ours == theirs, (msg.name, data.hex())
        for k, v in ours.items():  # exact, not approximately equal
            assert type(v) is type(theirs[k]) or (isinstance(v, int) and isinstance(theirs[k], int)), k


def test_scalings_and_ranges_in_protocol_match_the_dbc() -> None:
    vc = DB.get_message_by_name("VALVE_CMD_1").get_signal_by_name("P_ag_set")
    pf = DB.get_message_by_name("PRESSURE_FB_1").get_signal_by_name("P_ag_meas")
    q = DB.get_message_by_name("ENCODER_FB_10").get_signal_by_name("Q1")
    assert (vc.scale, vc.unit) == (p.P_SET_SCALE, "bar")
    assert math.isclose(vc.maximum, p.P_SET_MAX) and vc.minimum == p.P_SET_MIN
    assert (pf.scale, pf.unit, pf.is_signed) == (p.P_MEAS_SCALE, "bar", True)
    assert math.isclose(pf.minimum, p.P_MEAS_MIN) and math.isclose(pf.maximum, p.P_MEAS_MAX)
    assert (q.scale, q.unit, q.is_signed) == (p.Q_SCALE, "rad", True)
    assert q.maximum > math.pi and q.minimum < -math.pi  # +/- pi with 1e-4 rad resolution
    assert vc.scale <= 0.0002 and vc.maximum >= 6.5 and pf.scale <= 0.0002 and pf.maximum >= 6.5


def test_value_tables_match_the_enums() -> None:
    hb = DB.get_message_by_name("HEARTBEAT_1")
    assert {int(k): str(v) for k, v in hb.get_signal_by_name("State").choices.items()} == {
        int(s): s.name for s in p.BoardState}
    assert {int(k): str(v) for k, v in hb.get_signal_by_name("Error_code").choices.items()} == {
        int(e): e.name for e in p.ErrorCode}
    assert {int(k): str(v) for k, v in hb.get_signal_by_name("NMT_state").choices.items()} == {
        int(s): s.name for s in p.NmtState}
    q = DB.get_message_by_name("ENCODER_FB_10").get_signal_by_name("Q1")
    assert {int(k): str(v) for k, v in q.choices.items()} == {p.Q_FAULT_RAW: "SENSOR_FAULT"}


def test_protocol_version_and_ids_in_the_dbc() -> None:
    assert DB.dbc.attributes["ProtocolVersion"].value == p.PROTOCOL_VERSION
    assert DB.version == f"softarm-{p.PROTOCOL_VERSION}"
    ids = {m.name: m.frame_id for m in MESSAGES}
    # arbitration by safety role: SYNC, EMCY, encoder, valve commands, pressures, heartbeats
    order = ["SYNC", "EMCY_1", "EMCY_10", "ENCODER_FB_10", "VALVE_CMD_1", "VALVE_CMD_3", "PRESSURE_FB_1",
             "PRESSURE_FB_3", "HEARTBEAT_1"]
    assert [ids[n] for n in order] == sorted(ids[n] for n in order)
    assert max(ids[n] for n in ids if n.startswith("ENCODER")) < min(ids[n] for n in ids if n.startswith("VALVE"))
    assert max(ids[n] for n in ids if n.startswith("VALVE")) < min(ids[n] for n in ids if n.startswith("PRESSURE"))
    nmt = DB.get_message_by_name("NMT").get_signal_by_name("NMT_Command")
    assert {int(k): str(v) for k, v in nmt.choices.items()} == {int(c): c.name for c in p.NmtCommand}


def test_cycle_times_in_the_dbc() -> None:
    assert DB.get_message_by_name("SYNC").cycle_time == 2  # default 500 Hz loop
    assert DB.get_message_by_name("HEARTBEAT_10").cycle_time == 100


def test_crc8h2f_check_value_data_id_and_length() -> None:
    assert crc8_h2f(b"123456789") == 0xDF  # the catalogued check value of CRC-8H2F (AUTOSAR)
    assert crc8_j1850(b"123456789") == 0x4B  # protocol 1's CRC-8/SAE-J1850, kept to recognise old frames
    data = bytes(CODECS[0x201].encode_signals({"Counter": 3, "P_ag_set": 2.5, "P_ant_set": 1.25}))
    assert data[0] == crc8_h2f(bytes([0x01, 0x02, 6]) + data[1:])  # id low, id high, length, payload 1..
    assert frame_crc(id_seed(0x201, 6), data) == data[0]
    assert not crc_ok(id_seed(0x202, 6), data)  # the same payload copied onto another board's id fails
    assert not crc_ok(id_seed(0x201, 5), data[:5])  # cut short: the length is covered
    assert not is_protocol1(0x201, data)
    for i in range(1, len(data)):
        for bit in range(8):
            bad = bytearray(data)
            bad[i] ^= 1 << bit
            assert not crc_ok(id_seed(0x201, 6), bad)  # every single-bit error is caught
    emcy = CODECS[0x81]
    e = emcy.encode(p.ErrorCode.COMMAND_TIMEOUT, p.BoardState.SAFE, 51)  # type: ignore[call-arg]
    assert e[7] == crc8_h2f(bytes([0x81, 0x00, 8]) + e[:7])  # EMCY: CRC in the last vendor byte
    assert e[:3] == bytes([0x50, 0x82, 0x11])  # CiA 301 0x8250 RPDO timeout, error register generic+comm


def test_saturation_is_documented_behaviour() -> None:
    c = CODECS[0x201]
    assert c.decode(c.encode(0, 99.0, -3.0))[2:] == (pytest.approx(6.5535), 0.0)  # type: ignore[union-attr,call-arg]
    assert c.decode(c.encode(0, float("nan"), 0.0))[2] == 0.0  # type: ignore[union-attr,call-arg]
    e = CODECS[0x18A]
    assert e.decode(e.encode(1, 0, 4.0, -4.0, math.pi))[2:] == (  # type: ignore[union-attr,call-arg]
        0, pytest.approx(3.2767), pytest.approx(-3.2767), pytest.approx(math.pi, abs=5e-5))
    f = e.decode(e.encode(7, 0, 0.5, float("nan"), -0.5))  # type: ignore[union-attr,call-arg]
    assert f[2] == p.STATUS_SENSOR_FAULT and math.isnan(f[4]) and f[3] == pytest.approx(0.5)  # type: ignore[misc]
    s = CODECS[0x80]
    assert [s.encode(k)[0] for k in (0, 1, 240, 241, 999)] == [1, 1, 240, 240, 240]  # type: ignore[call-arg]
