"""The softarm CAN protocol (config/softarm.dbc): codecs, E2E protection, bus load, bus factory, board proxy."""

from .bus import EchoFilterBus, open_bus
from .busload import BusLoad, bus_load, frame_bits, max_rate_hz
from .layout import BoardLayout, ValveBoardSpec
from .link import BoardLink, BoardStatus, BusHealth, EncoderReading, FaultEvent, PressureReading
from .protocol import BoardState, ErrorCode, NmtCommand

__all__ = [
    "BoardLayout", "BoardLink", "BoardState", "BoardStatus", "BusHealth", "BusLoad", "EchoFilterBus",
    "EncoderReading", "ErrorCode", "FaultEvent", "NmtCommand", "PressureReading", "ValveBoardSpec", "bus_load",
    "frame_bits", "max_rate_hz", "open_bus",
]
