"""Precompiled ``struct`` codecs for every softarm CAN message (no cantools at run time).

One codec object per frame id, built once; ``encode`` returns the frame payload, ``decode`` the raw fields
as a plain tuple (no CRC/counter check: see :mod:`drivers.can.e2e` and :class:`drivers.can.link.BoardLink`).
Physical values are clamped to the DBC signal range before quantisation (``round(value / scale)``, the
same arithmetic as cantools) and NaN encodes as raw 0 (an encoder angle: the fault value -32768) — an
out-of-range setpoint saturates, it never wraps. Enumerations, node ids and SYNC counters / echoes
(1..240) saturate too; only the valve commands' rolling counter wraps (modulo 256).

``encode_signals``/``decode_signals`` speak DBC signal names (for tools and the cantools agreement tests);
the real-time loop uses ``encode``/``decode``.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from typing import Any

from . import protocol as p
from .e2e import frame_crc, id_seed

_U16_MAX = 65535


def _u16(value: float, scale: float, hi: float) -> int:
    if value >= hi:
        return _U16_MAX
    if value > 0.0:
        return round(value / scale)
    return 0  # negative and NaN


def _s16(value: float, scale: float, lo: float, hi: float) -> int:
    if value >= hi:
        return 32767
    if value <= lo:
        return -32768
    if value == value:
        return round(value / scale)
    return 0  # NaN


def _byte(value: int) -> int:
    return min(max(int(value), 0), 255)


def _bit(value: Any) -> int:
    return min(max(int(value), 0), 1)


class _E2ECodec:
    """Common part of the CRC-protected frames (CRC byte at ``crc_pos``)."""

    __slots__ = ("can_id", "node_id", "seed", "name")
    base = 0
    dlc = 0
    kind = ""
    crc_pos = 0

    def __init__(self, node_id: int) -> None:
        self.node_id = node_id
        self.can_id = self.base + node_id
        self.seed = id_seed(self.can_id, self.dlc)
        self.name = f"{self.kind}_{node_id}"

    def _seal(self, buf: bytearray) -> bytearray:
        buf[self.crc_pos] = frame_crc(self.seed, buf, self.crc_pos)
        return buf


def _sync(value: int) -> int:
    """A SYNC counter / echo saturated to 1..240 (0 and anything above are not SYNC counter values)."""
    return min(max(int(value), 1), p.SYNC_MODULO)


class ValveCmdCodec(_E2ECodec):
    """VALVE_CMD_n (RPDO1, 0x200 + n): agonist/antagonist pressure setpoints, 0..6.5535 bar at 0.1 mbar."""

    __slots__ = ()
    base, dlc, kind = p.VALVE_CMD_BASE, p.VALVE_CMD_DLC, "VALVE_CMD"
    _st = struct.Struct("<BBHH")

    def encode(self, counter: int, p_ag_bar: float, p_ant_bar: float) -> bytearray:
        sc, hi = p.P_SET_SCALE, p.P_SET_MAX
        return self._seal(bytearray(self._st.pack(0, counter & 0xFF, _u16(p_ag_bar, sc, hi), _u16(p_ant_bar, sc, hi))))

    def decode(self, data: bytes | bytearray) -> tuple[int, int, float, float]:
        """(crc, counter, p_ag_bar, p_ant_bar)."""
        crc, c, a, b = self._st.unpack(data)
        return crc, c, a * p.P_SET_SCALE, b * p.P_SET_SCALE

    def encode_signals(self, s: Mapping[str, Any]) -> bytearray:
        return self.encode(int(s["Counter"]), float(s["P_ag_set"]), float(s["P_ant_set"]))

    def decode_signals(self, data: bytes | bytearray) -> dict[str, Any]:
        crc, c, a, b = self.decode(data)
        return {"CRC": crc, "Counter": c, "P_ag_set": a, "P_ant_set": b}


class PressureFbCodec(_E2ECodec):
    """PRESSURE_FB_n (TPDO2, 0x280 + n): SYNC echo, status bits, measured pressures +/-6.55 bar at 0.2 mbar."""

    __slots__ = ()
    base, dlc, kind = p.PRESSURE_FB_BASE, p.PRESSURE_FB_DLC, "PRESSURE_FB"
    _st = struct.Struct("<BBBhh")

    def encode(self, sync_echo: int, status: int, p_ag_bar: float, p_ant_bar: float) -> bytearray:
        return self._seal(bytearray(self._st.pack(
            0, _sync(sync_echo), status & 0x07,
            _s16(p_ag_bar, p.P_MEAS_SCALE, p.P_MEAS_MIN, p.P_MEAS_MAX),
            _s16(p_ant_bar, p.P_MEAS_SCALE, p.P_MEAS_MIN, p.P_MEAS_MAX))))

    def decode(self, data: bytes | bytearray) -> tuple[int, int, int, float, float]:
        """(crc, sync echo, status bits, p_ag_bar, p_ant_bar)."""
        crc, e, st, a, b = self._st.unpack(data)
        return crc, e, st & 0x07, a * p.P_MEAS_SCALE, b * p.P_MEAS_SCALE

    def encode_signals(self, s: Mapping[str, Any]) -> bytearray:
        status = (_bit(s["Safe_pressure"]) * p.STATUS_SAFE_PRESSURE | _bit(s["Cmd_error"]) * p.STATUS_CMD_ERROR
                  | _bit(s["Sensor_fault"]) * p.STATUS_SENSOR_FAULT)
        return self.encode(int(s["Sync_echo"]), status, float(s["P_ag_meas"]), float(s["P_ant_meas"]))

    def decode_signals(self, data: bytes | bytearray) -> dict[str, Any]:
        crc, e, st, a, b = self.decode(data)
        return {"CRC": crc, "Sync_echo": e, "Safe_pressure": st & 1, "Cmd_error": (st >> 1) & 1,
                "Sensor_fault": (st >> 2) & 1, "P_ag_meas": a, "P_ant_meas": b}


def _q(value: float) -> int:
    """Encoder raw value: +/-3.2767 rad saturated; NaN (no valid reading) is the fault value -32768."""
    if value != value:
        return p.Q_FAULT_RAW
    return _s16(value, p.Q_SCALE, p.Q_MIN, p.Q_MAX) if value > p.Q_MIN else -32767


class EncoderFbCodec(_E2ECodec):
    """ENCODER_FB_n (TPDO1, 0x180 + n): SYNC echo, q1..q3 +/-3.2767 rad at 1e-4 rad; raw -32768 = that
    joint's sensor failed (the frame has no room for status bits, and a sentinel says which joint)."""

    __slots__ = ()
    base, dlc, kind = p.ENCODER_FB_BASE, p.ENCODER_FB_DLC, "ENCODER_FB"
    _st = struct.Struct("<BBhhh")

    def encode(self, sync_echo: int, status: int, q1: float, q2: float, q3: float) -> bytearray:
        """``status & STATUS_SENSOR_FAULT`` marks every joint failed; a NaN angle marks that joint."""
        if status & p.STATUS_SENSOR_FAULT:
            q1 = q2 = q3 = math.nan
        return self._seal(bytearray(self._st.pack(0, _sync(sync_echo), _q(q1), _q(q2), _q(q3))))

    def decode(self, data: bytes | bytearray) -> tuple[int, int, int, float, float, float]:
        """(crc, sync echo, status bits, q1, q2, q3) in rad; a failed joint reads NaN and sets
        STATUS_SENSOR_FAULT."""
        crc, e, a, b, c = self._st.unpack(data)
        sc, f = p.Q_SCALE, p.Q_FAULT_RAW
        st = p.STATUS_SENSOR_FAULT if f in (a, b, c) else 0
        return (crc, e, st, math.nan if a == f else a * sc, math.nan if b == f else b * sc,
                math.nan if c == f else c * sc)

    def encode_signals(self, s: Mapping[str, Any]) -> bytearray:
        return self.encode(int(s["Sync_echo"]), 0, float(s["Q1"]), float(s["Q2"]), float(s["Q3"]))

    def decode_signals(self, data: bytes | bytearray) -> dict[str, Any]:
        """DBC view: raw * scale as cantools gives it (-3.2768 = the SENSOR_FAULT value of the table)."""
        crc, e, a, b, c = self._st.unpack(data)
        sc = p.Q_SCALE
        return {"CRC": crc, "Sync_echo": e, "Q1": a * sc, "Q2": b * sc, "Q3": c * sc}


class HeartbeatCodec:
    """HEARTBEAT_n (0x700 + n): CiA 301 heartbeat — NMT state in byte 0 — then softarm's device state,
    error code and protocol version (a CANopen heartbeat consumer reads byte 0 only). No E2E: a heartbeat
    proves liveness by its timing, as in CANopen."""

    __slots__ = ("can_id", "node_id", "name")
    base, dlc, kind = p.HEARTBEAT_BASE, p.HEARTBEAT_DLC, "HEARTBEAT"
    _st = struct.Struct("<BBBB")

    def __init__(self, node_id: int) -> None:
        self.node_id = node_id
        self.can_id = self.base + node_id
        self.name = f"{self.kind}_{node_id}"

    def encode(self, state: int, error_code: int, version: int = p.PROTOCOL_VERSION) -> bytearray:
        """From the device ``state`` (BoardState); the NMT state byte follows from it (protocol.nmt_state)."""
        st = _byte(state)
        try:
            nmt = int(p.nmt_state(st))
        except ValueError:
            nmt = int(p.NmtState.PRE_OPERATIONAL)
        return bytearray(self._st.pack(nmt, st, _byte(error_code), _byte(version)))

    def decode(self, data: bytes | bytearray) -> tuple[int, int, int, int]:
        """(nmt_state, device state, error_code, protocol version)."""
        nmt, st, err, ver = self._st.unpack(data)
        return nmt & 0x7F, st, err, ver

    def encode_signals(self, s: Mapping[str, Any]) -> bytearray:
        return bytearray(self._st.pack(min(_byte(s["NMT_state"]), 0x7F), _byte(s["State"]), _byte(s["Error_code"]),
                                       _byte(s["Protocol_version"])))

    def decode_signals(self, data: bytes | bytearray) -> dict[str, Any]:
        nmt, st, err, ver = self._st.unpack(data)
        return {"NMT_state": nmt & 0x7F, "State": st, "Error_code": err, "Protocol_version": ver}


class EmcyCodec(_E2ECodec):
    """EMCY_n (0x080 + n): CiA 301 emergency — error code (u16), error register, five vendor bytes:
    softarm error code, state after the fault, 16-bit detail, CRC-8H2F (byte 7)."""

    __slots__ = ()
    base, dlc, kind = p.EMCY_BASE, p.EMCY_DLC, "EMCY"
    crc_pos = 7
    _st = struct.Struct("<HBBBHB")

    def encode(self, error_code: int, state: int, detail: int) -> bytearray:
        """The CiA 301 code and error register follow from ``error_code`` (protocol.EMCY_CODES)."""
        err = _byte(error_code)
        eec, reg = p.EMCY_CODES.get(err, (0xFF00 | err, 0x81))
        return self.encode_raw(eec, reg, err, state, detail)

    def encode_raw(self, eec: int, register: int, error_code: int, state: int, detail: int) -> bytearray:
        detail = min(max(int(detail), 0), 0xFFFF)
        return self._seal(bytearray(self._st.pack(min(max(int(eec), 0), 0xFFFF), _byte(register),
                                                  _byte(error_code), _byte(state), detail, 0)))

    def decode(self, data: bytes | bytearray) -> tuple[int, int, int, int, int, int]:
        """(crc, CiA error code, error register, softarm error_code, state, detail)."""
        eec, reg, err, st, detail, crc = self._st.unpack(data)
        return crc, eec, reg, err, st, detail

    def encode_signals(self, s: Mapping[str, Any]) -> bytearray:
        return self.encode_raw(int(s["Emcy_code"]), int(s["Error_register"]), int(s["Error_code"]),
                               int(s["State"]), int(s["Detail"]))

    def decode_signals(self, data: bytes | bytearray) -> dict[str, Any]:
        crc, eec, reg, err, st, detail = self.decode(data)
        return {"Emcy_code": eec, "Error_register": reg, "Error_code": err, "State": st, "Detail": detail,
                "CRC": crc}


class NmtCodec:
    """NMT (0x000): command byte and target node (0 = all nodes). Not E2E-protected, as in CiA 301."""

    can_id, dlc, name = p.NMT_ID, p.NMT_DLC, "NMT"
    _st = struct.Struct("<BB")

    def encode(self, command: int, node: int) -> bytes:
        return self._st.pack(_byte(command), min(max(int(node), 0), 127))

    def decode(self, data: bytes | bytearray) -> tuple[int, int]:
        """(command, node)."""
        c, n = self._st.unpack(data)
        return c, n

    def encode_signals(self, s: Mapping[str, Any]) -> bytes:
        return self.encode(int(s["NMT_Command"]), int(s["NMT_Node"]))

    def decode_signals(self, data: bytes | bytearray) -> dict[str, Any]:
        c, n = self.decode(data)
        return {"NMT_Command": c, "NMT_Node": n}


class SyncCodec:
    """SYNC (0x080): the CiA 301 SYNC counter, 1..240 (a sampling trigger, deliberately not E2E-protected)."""

    can_id, dlc, name = p.SYNC_ID, p.SYNC_DLC, "SYNC"

    def encode(self, counter: int) -> bytes:
        return bytes((_sync(counter),))

    def decode(self, data: bytes | bytearray) -> int:
        return data[0]

    def encode_signals(self, s: Mapping[str, Any]) -> bytes:
        return self.encode(int(s["SYNC_Counter"]))

    def decode_signals(self, data: bytes | bytearray) -> dict[str, Any]:
        return {"SYNC_Counter": self.decode(data)}


AnyCodec = (ValveCmdCodec | PressureFbCodec | EncoderFbCodec | HeartbeatCodec | EmcyCodec | NmtCodec
            | SyncCodec)


def codecs_for(valve_nodes: tuple[int, ...], encoder_node: int) -> dict[int, AnyCodec]:
    """Every frame of a bus with these boards, keyed by CAN id (what the DBC of that layout lists)."""
    out: dict[int, AnyCodec] = {p.NMT_ID: NmtCodec(), p.SYNC_ID: SyncCodec()}
    per_node: list[_E2ECodec | HeartbeatCodec] = []
    for n in valve_nodes:
        per_node += [ValveCmdCodec(n), PressureFbCodec(n), HeartbeatCodec(n), EmcyCodec(n)]
    per_node += [EncoderFbCodec(encoder_node), HeartbeatCodec(encoder_node), EmcyCodec(encoder_node)]
    for c in per_node:
        out[c.can_id] = c  # type: ignore[assignment]
    return out
