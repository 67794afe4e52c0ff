"""Identifiers, lengths, scalings and value tables of the softarm CAN protocol (config/softarm.dbc).

CANopen-like id scheme (CiA 301 function codes, 11-bit ids = function base + node id) so the usual tools
recognise the traffic, without the CANopen stack: the DBC is the contract, these constants mirror it and
tests/test_can_codec.py holds them to it.
"""

from __future__ import annotations

from enum import IntEnum

NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080  # + node id (1..127), event-driven fault frame
FEEDBACK_BASE = 0x180  # + node id: pressure feedback of a valve board, encoder feedback of the encoder board
VALVE_CMD_BASE = 0x200  # + node id: pressure setpoints to a valve board
HEARTBEAT_BASE = 0x700  # + node id

NMT_DLC = 2
SYNC_DLC = 1
VALVE_CMD_DLC = 6
PRESSURE_FB_DLC = 6
ENCODER_FB_DLC = 8
HEARTBEAT_DLC = 4
EMCY_DLC = 6

# physical scalings (value = raw * scale); ranges are the DBC [min|max] and what the codecs clamp to
P_SET_SCALE = 0.0001  # bar per bit, unsigned 16 bit
P_SET_MIN, P_SET_MAX = 0.0, 65535 * P_SET_SCALE
P_MEAS_SCALE = 0.0002  # bar per bit, signed 16 bit (a noisy sensor may read slightly below 0 bar)
P_MEAS_MIN, P_MEAS_MAX = -32768 * P_MEAS_SCALE, 32767 * P_MEAS_SCALE
Q_SCALE = 0.0001  # rad per bit, signed 16 bit: +/- 3.2767 rad covers +/- pi
Q_MIN, Q_MAX = -32768 * Q_SCALE, 32767 * Q_SCALE

COUNTER_MODULO = 16  # 4-bit rolling counter of every E2E-protected frame


class NmtCommand(IntEnum):
    """Network management command byte (CiA 301 values)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class BoardState(IntEnum):
    """State byte of heartbeats and fault frames; CiA 301 codes plus SAFE and FAULT."""

    INIT = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    SAFE = 0x10  # watchdog tripped: valves at safe pressures until NMT START or reset
    FAULT = 0x11
    PRE_OPERATIONAL = 0x7F


class ErrorCode(IntEnum):
    """Error code byte of heartbeats and fault frames."""

    NONE = 0x00
    COMMAND_TIMEOUT = 0x01  # watchdog: no valid valve command for watchdog_timeout_ms
    COMMAND_CRC = 0x02  # a valve command failed its CRC
    COMMAND_COUNTER = 0x03  # a valve command repeated its counter
    COMMAND_LENGTH = 0x04
    SENSOR_FAULT = 0x05
    INTERNAL = 0x10


# status bits (upper nibble of byte 1) of the feedback frames
STATUS_SAFE_PRESSURE = 0x1  # valves held at the safe pressures (not operational, or watchdog tripped)
STATUS_CMD_ERROR = 0x2  # a command frame was rejected since the previous feedback frame
STATUS_SENSOR_FAULT = 0x4
