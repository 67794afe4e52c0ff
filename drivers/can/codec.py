"""Precompiled ``struct`` codecs for every softarm CAN message (no cantools at run time).

One codec object per frame id, built once; ``encode`` returns the frame payload, ``decode`` the raw fields
as a plain tuple (no CRC/counter check: see :mod:`drivers.can.e2e` and :class:`drivers.can.link.BoardLink`).
Physical values are clamped to the DBC signal range before quantisation (``round(value / scale)``, the
same arithmetic as cantools) and NaN encodes as raw 0 — an out-of-range setpoint saturates, it never wraps.
Enumerations and node ids saturate too; only rolling counters wrap (modulo 16, SYNC modulo 256).

``encode_signals``/``decode_signals`` speak DBC signal names (for tools and the cantools agreement tests);
the real-time loop uses ``encode``/``decode``.
"""

from __future__ import annotations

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
    """Common part of the CRC + counter protected frames."""

    __slots__ = ("can_id", "node_id", "seed", "name")
    base = 0
    dlc = 0
    kind = ""

    def __init__(self, node_id: int) -> None:
        self.node_id = node_id
        self.can_id = self.base + node_id
        self.seed = id_seed(self.can_id)
        self.name = f"{self.kind}_{node_id}"

    def _seal(self, buf: bytearray) -> bytearray:
        buf[0] = frame_crc(self.seed, buf)
        return buf


class ValveCmdCodec(_E2ECodec):
    """VALVE_CMD_n (0x200 + n): agonist/antagonist pressure setpoints, 0..6.5535 bar at 0.1 mbar."""

    __slots__ = ()
    base, dlc, kind = p.VALVE_CMD_BASE, p.VALVE_CMD_DLC, "VALVE_CMD"
    _st = struct.Struct("<BBHH")

    def encode(self, counter: int, p_ag_bar: float, p_ant_bar: float) -> bytearray:
        sc, hi = p.P_SET_SCALE, p.P_SET_MAX
        return self._seal(bytearray(self._st.pack(0, counter & 0x0F, _u16(p_ag_bar, sc, hi), _u16(p_ant_bar, sc, hi))))

    def decode(self, data: bytes | bytearray) -> tuple[int, int, float, float]:
        """(crc, counter, p_ag_bar, p_ant_bar)."""
        crc, cs, a, b = self._st.unpack(data)
        return crc, cs & 0x0F, a * p.P_SET_SCALE, b * p.P_SET_SCALE

    def encode_signals(self, s: Mapping[str, Any]) -> bytearray:
        return self.encode(int(s["Counter"]), float(s["P_ag_set"]), float(s["P_ant_set"]))

    def decode_signals(self, data: bytes | bytearray) -> dict[str, Any]:
        crc, c, a, b = self.decode(data)
        return {"CRC": crc, "Counter": c, "P_ag_set": a, "P_ant_set": b}


class PressureFbCodec(_E2ECodec):
    """PRESSURE_FB_n (0x180 + n): measured pressures, +/-6.55 bar at 0.2 mbar, status nibble."""

    __slots__ = ()
    base, dlc, kind = p.FEEDBACK_BASE, p.PRESSURE_FB_DLC, "PRESSURE_FB"
    _st = struct.Struct("<BBhh")

    def encode(self, counter: int, status: int, p_ag_bar: float, p_ant_bar: float) -> bytearray:
        return self._seal(bytearray(self._st.pack(
            0, (counter & 0x0F) | ((status & 0x07) << 4),
            _s16(p_ag_bar, p.P_MEAS_SCALE, p.P_MEAS_MIN, p.P_MEAS_MAX),
            _s16(p_ant_bar, p.P_MEAS_SCALE, p.P_MEAS_MIN, p.P_MEAS_MAX))))

    def decode(self, data: bytes | bytearray) -> tuple[int, int, int, float, float]:
        """(crc, counter, status bits, p_ag_bar, p_ant_bar)."""
        crc, cs, a, b = self._st.unpack(data)
        return crc, cs & 0x0F, (cs >> 4) & 0x07, a * p.P_MEAS_SCALE, b * p.P_MEAS_SCALE

    def encode_signals(self, s: Mapping[str, Any]) -> bytearray:
        status = (_bit(s["Safe_pressure"]) * p.STATUS_SAFE_PRESSURE | _bit(s["Cmd_error"]) * p.STATUS_CMD_ERROR
                  | _bit(s["Sensor_fault"]) * p.STATUS_SENSOR_FAULT)
        return self.encode(int(s["Counter"]), status, float(s["P_ag_meas"]), float(s["P_ant_meas"]))

    def decode_signals(self, data: bytes | bytearray) -> dict[str, Any]:
        crc, c, st, a, b = self.decode(data)
        return {"CRC": crc, "Counter": c, "Safe_pressure": st & 1, "Cmd_error": (st >> 1) & 1,
                "Sensor_fault": (st >> 2) & 1, "P_ag_meas": a, "P_ant_meas": b}


class EncoderFbCodec(_E2ECodec):
    """ENCODER_FB_n (0x180 + n): q1..q3, +/-3.2767 rad at 1e-4 rad, sensor-fault bit."""

    __slots__ = ()
    base, dlc, kind = p.FEEDBACK_BASE, p.ENCODER_FB_DLC, "ENCODER_FB"
    _st = struct.Struct("<BBhhh")

    def encode(self, counter: int, status: int, q1: float, q2: float, q3: float) -> bytearray:
        lo, hi, sc = p.Q_MIN, p.Q_MAX, p.Q_SCALE
        return self._seal(bytearray(self._st.pack(
            0, (counter & 0x0F) | ((status & p.STATUS_SENSOR_FAULT) << 4),
            _s16(q1, sc, lo, hi), _s16(q2, sc, lo, hi), _s16(q3, sc, lo, hi))))

    def decode(self, data: bytes | bytearray) -> tuple[int, int, int, float, float, float]:
        """(crc, counter, status bits, q1, q2, q3) in rad."""
        crc, cs, a, b, c = self._st.unpack(data)
        sc = p.Q_SCALE
        return crc, cs & 0x0F, (cs >> 4) & p.STATUS_SENSOR_FAULT, a * sc, b * sc, c * sc

    def encode_signals(self, s: Mapping[str, Any]) -> bytearray:
        return self.encode(int(s["Counter"]), _bit(s["Sensor_fault"]) * p.STATUS_SENSOR_FAULT,
                           float(s["Q1"]), float(s["Q2"]), float(s["Q3"]))

    def decode_signals(self, data: bytes | bytearray) -> dict[str, Any]:
        crc, c, st, a, b, d = self.decode(data)
        return {"CRC": crc, "Counter": c, "Sensor_fault": (st >> 2) & 1, "Q1": a, "Q2": b, "Q3": d}


class HeartbeatCodec(_E2ECodec):
    """HEARTBEAT_n (0x700 + n): board state and current error code."""

    __slots__ = ()
    base, dlc, kind = p.HEARTBEAT_BASE, p.HEARTBEAT_DLC, "HEARTBEAT"
    _st = struct.Struct("<BBBB")

    def encode(self, counter: int, state: int, error_code: int) -> bytearray:
        return self._seal(bytearray(self._st.pack(0, counter & 0x0F, _byte(state), _byte(error_code))))

    def decode(self, data: bytes | bytearray) -> tuple[int, int, int, int]:
        """(crc, counter, state, error_code)."""
        crc, c, st, err = self._st.unpack(data)
        return crc, c & 0x0F, st, err

    def encode_signals(self, s: Mapping[str, Any]) -> bytearray:
        return self.encode(int(s["Counter"]), int(s["State"]), int(s["Error_code"]))

    def decode_signals(self, data: bytes | bytearray) -> dict[str, Any]:
        crc, c, st, err = self.decode(data)
        return {"CRC": crc, "Counter": c, "State": st, "Error_code": err}


class EmcyCodec(_E2ECodec):
    """EMCY_n (0x080 + n): fault event — error code, state after the fault, 16-bit detail."""

    __slots__ = ()
    base, dlc, kind = p.EMCY_BASE, p.EMCY_DLC, "EMCY"
    _st = struct.Struct("<BBBBH")

    def encode(self, counter: int, error_code: int, state: int, detail: int) -> bytearray:
        detail = min(max(int(detail), 0), 0xFFFF)
        return self._seal(bytearray(self._st.pack(0, counter & 0x0F, _byte(error_code), _byte(state), detail)))

    def decode(self, data: bytes | bytearray) -> tuple[int, int, int, int, int]:
        """(crc, counter, error_code, state, detail)."""
        crc, c, err, st, detail = self._st.unpack(data)
        return crc, c & 0x0F, err, st, detail

    def encode_signals(self, s: Mapping[str, Any]) -> bytearray:
        return self.encode(int(s["Counter"]), int(s["Error_code"]), int(s["State"]), int(s["Detail"]))

    def decode_signals(self, data: bytes | bytearray) -> dict[str, Any]:
        crc, c, err, st, detail = self.decode(data)
        return {"CRC": crc, "Counter": c, "Error_code": err, "State": st, "Detail": detail}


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
    """SYNC (0x080): one rolling byte, 0..255 (a sampling trigger, deliberately not E2E-protected)."""

    can_id, dlc, name = p.SYNC_ID, p.SYNC_DLC, "SYNC"

    def encode(self, counter: int) -> bytes:
        return bytes((counter & 0xFF,))  # rolling: wraps, like every counter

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
    per_node: list[_E2ECodec] = []
    for n in valve_nodes:
        per_node += [ValveCmdCodec(n), PressureFbCodec(n), HeartbeatCodec(n), EmcyCodec(n)]
    per_node += [EncoderFbCodec(encoder_node), HeartbeatCodec(encoder_node), EmcyCodec(encoder_node)]
    for c in per_node:
        out[c.can_id] = c  # type: ignore[assignment]
    return out
