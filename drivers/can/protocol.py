"""Identifiers, lengths, scalings and value tables of the softarm CAN protocol (config/softarm.dbc).

Protocol version 2 (docs/can-protocol.md). CANopen-conformant where CANopen defines the frame — NMT,
SYNC (counter 1..240), EMCY (8 bytes: error code, error register, vendor bytes), heartbeat (NMT state in
byte 0) — and CiA 301 predefined-connection-set ids (function base + node id), so a CANopen tool reads
the traffic; the cyclic PDOs carry softarm's E2E protection. The DBC is the contract, these constants
mirror it and tests/test_can_codec.py holds them to it.

Arbitration order (lower id wins) follows what the control needs first in a cycle: NMT, SYNC, EMCY
(faults), the encoder (TPDO1, the position the control and the plausibility checks run on), the valve
commands (RPDO1, the actuation and the safe state), the pressures (TPDO2), heartbeats last.
"""

from __future__ import annotations

from enum import IntEnum

PROTOCOL_VERSION = 2  # in every heartbeat (byte 3) and in the DBC (BA_ "ProtocolVersion")

NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080  # + node id (1..127), event-driven fault frame
ENCODER_FB_BASE = 0x180  # TPDO1 + node id: encoder feedback
VALVE_CMD_BASE = 0x200  # RPDO1 + node id: pressure setpoints to a valve board
PRESSURE_FB_BASE = 0x280  # TPDO2 + node id: pressure feedback of a valve board
HEARTBEAT_BASE = 0x700  # + node id
FEEDBACK_BASE = ENCODER_FB_BASE  # kept for callers of protocol 1 names (the encoder's base)

NMT_DLC = 2
SYNC_DLC = 1
VALVE_CMD_DLC = 6
PRESSURE_FB_DLC = 7
ENCODER_FB_DLC = 8
HEARTBEAT_DLC = 4
EMCY_DLC = 8

# physical scalings (value = raw * scale); ranges are the DBC [min|max] and what the codecs clamp to
P_SET_SCALE = 0.0001  # bar per bit, unsigned 16 bit
P_SET_MIN, P_SET_MAX = 0.0, 65535 * P_SET_SCALE
P_MEAS_SCALE = 0.0002  # bar per bit, signed 16 bit (a noisy sensor may read slightly below 0 bar)
P_MEAS_MIN, P_MEAS_MAX = -32768 * P_MEAS_SCALE, 32767 * P_MEAS_SCALE
Q_SCALE = 0.0001  # rad per bit, signed 16 bit: +/- 3.2767 rad covers +/- pi
Q_FAULT_RAW = -32768  # raw encoder value "no valid reading" (sensor fault of that joint)
Q_MIN, Q_MAX = -32767 * Q_SCALE, 32767 * Q_SCALE

SYNC_MODULO = 240  # CiA 301 SYNC counter runs 1..240 (synchronous counter overflow value 240)
COUNTER_MODULO = 256  # 8-bit rolling counter of the valve commands
COUNTER_MODULO_V1 = 16  # protocol 1's 4-bit counter (only to recognise protocol-1 frames)


class NmtCommand(IntEnum):
    """Network management command byte (CiA 301 values)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    """CiA 301 NMT state codes (heartbeat byte 0)."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class BoardState(IntEnum):
    """A board's device state (heartbeat byte 1, EMCY vendor byte): CiA 301 codes plus SAFE and FAULT."""

    INIT = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    SAFE = 0x10  # watchdog tripped: valves at safe pressures until NMT START or reset
    FAULT = 0x11
    PRE_OPERATIONAL = 0x7F


def nmt_state(state: int) -> NmtState:
    """The NMT state a board in device ``state`` reports: SAFE and FAULT follow CiA 301's error behaviour
    (object 0x1029 default: an operational device with a communication or device error goes pre-operational)."""
    if state == BoardState.INIT:
        return NmtState.BOOT_UP
    if state in (BoardState.STOPPED, BoardState.OPERATIONAL):
        return NmtState(int(state))
    return NmtState.PRE_OPERATIONAL


class ErrorCode(IntEnum):
    """softarm error code (heartbeat byte 2, EMCY vendor byte 0)."""

    NONE = 0x00
    COMMAND_TIMEOUT = 0x01  # watchdog: no valid valve command for watchdog_timeout_ms
    COMMAND_CRC = 0x02  # a valve command failed its CRC
    COMMAND_COUNTER = 0x03  # a valve command repeated its counter
    COMMAND_LENGTH = 0x04
    SENSOR_FAULT = 0x05
    PROTOCOL_VERSION = 0x06  # a frame of another protocol version (detail: the version recognised)
    INTERNAL = 0x10


#: CiA 301 emergency error code (EMCY bytes 0-1) and error register bits (byte 2) of each softarm error
EMCY_CODES: dict[int, tuple[int, int]] = {
    ErrorCode.NONE: (0x0000, 0x00),  # error reset / no error
    ErrorCode.COMMAND_TIMEOUT: (0x8250, 0x11),  # RPDO timeout; generic + communication
    ErrorCode.COMMAND_CRC: (0x8200, 0x11),  # protocol error
    ErrorCode.COMMAND_COUNTER: (0x8200, 0x11),
    ErrorCode.COMMAND_LENGTH: (0x8210, 0x11),  # PDO not processed due to length error
    ErrorCode.SENSOR_FAULT: (0x5000, 0x81),  # device hardware; generic + manufacturer
    ErrorCode.PROTOCOL_VERSION: (0x8200, 0x91),  # protocol error; generic + communication + manufacturer
    ErrorCode.INTERNAL: (0x6100, 0x81),  # internal software
}

# status bits (byte 2) of the pressure feedback frames
STATUS_SAFE_PRESSURE = 0x1  # valves held at the safe pressures (not operational, or watchdog tripped)
STATUS_CMD_ERROR = 0x2  # a command frame was rejected since the previous feedback frame
STATUS_SENSOR_FAULT = 0x4  # pressure: a sensor fault; encoder: some joint read the Q_FAULT_RAW value


def sync_next(counter: int) -> int:
    """The SYNC counter after ``counter`` (1..240, 240 -> 1)."""
    return counter % SYNC_MODULO + 1


def sync_delta(previous: int, counter: int) -> int:
    """SYNCs from ``previous`` to ``counter`` (both 1..240): 0 = the same SYNC, 1 = the next one."""
    return (counter - previous) % SYNC_MODULO
