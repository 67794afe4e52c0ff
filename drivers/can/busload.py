"""Worst-case CAN bus load of a board layout at a control rate (docs/design.md#can-bus).

Classic frame, 11-bit id, ``s`` data bytes, worst-case bit stuffing:
``34 + 8 s + 13 + floor((34 + 8 s - 1) / 4)`` bits (8 bytes: 135 bits). Event frames (NMT, EMCY) are not
part of the cyclic load; they are rare and bounded by the boards' fault handling.
"""

from __future__ import annotations

from dataclasses import dataclass

from . import protocol as p
from .layout import BoardLayout


def frame_bits(data_bytes: int) -> int:
    """Worst-case length in bits of a classic CAN frame with an 11-bit id, including stuff bits and IFS."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, not {data_bytes}")
    return 34 + 8 * data_bytes + 13 + (34 + 8 * data_bytes - 1) // 4


@dataclass(frozen=True)
class LoadItem:
    name: str
    frames_per_s: float
    bits_per_frame: int

    @property
    def bits_per_s(self) -> float:
        return self.frames_per_s * self.bits_per_frame


@dataclass(frozen=True)
class BusLoad:
    bitrate: int
    rate_hz: float
    items: tuple[LoadItem, ...]

    @property
    def bits_per_s(self) -> float:
        return sum(i.bits_per_s for i in self.items)

    @property
    def load(self) -> float:
        """Fraction of the bit rate used in the worst case (1.0 = saturated)."""
        return self.bits_per_s / self.bitrate


def bus_load(layout: BoardLayout, rate_hz: float, bitrate: int) -> BusLoad:
    """Cyclic worst-case load: SYNC + valve commands + encoder at the loop rate, pressure feedback at
    rate / feedback_divider per board, heartbeats of every board at the heartbeat period."""
    n_valve = len(layout.valve)
    items = (
        LoadItem("SYNC", rate_hz, frame_bits(p.SYNC_DLC)),
        LoadItem("VALVE_CMD", rate_hz * n_valve, frame_bits(p.VALVE_CMD_DLC)),
        LoadItem("PRESSURE_FB", sum(rate_hz / v.feedback_divider for v in layout.valve),
                 frame_bits(p.PRESSURE_FB_DLC)),
        LoadItem("ENCODER_FB", rate_hz, frame_bits(p.ENCODER_FB_DLC)),
        LoadItem("HEARTBEAT", (n_valve + 1) / layout.heartbeat_period_s, frame_bits(p.HEARTBEAT_DLC)),
    )
    return BusLoad(bitrate=bitrate, rate_hz=rate_hz, items=items)


def max_rate_hz(layout: BoardLayout, bitrate: int, budget: float) -> float:
    """The highest loop rate whose worst-case load stays within ``budget`` (load is affine in the rate)."""
    hb = bus_load(layout, 0.0, bitrate).bits_per_s
    per_hz = bus_load(layout, 1.0, bitrate).bits_per_s - hb
    return max(0.0, (budget * bitrate - hb) / per_hz)
