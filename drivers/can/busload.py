"""Worst-case CAN bus load of a board layout at a control rate: the average and the worst single cycle
(docs/design.md#can-bus, docs/can-protocol.md "Bus load").

Classic frame, 11-bit id, ``s`` data bytes, worst-case bit stuffing:
``34 + 8 s + 13 + floor((34 + 8 s - 1) / 4)`` bits (8 bytes: 135 bits). CAN FD with bit-rate switch
(:func:`fd_frame_time_bits`): arbitration and end of frame at the nominal rate, the data phase at the
data rate; its length is given in nominal bit times. Event frames (NMT, EMCY) are not part of the cyclic
load; they are rare and bounded by the boards' fault handling.

:func:`cycle_schedule` lays the frames out cycle by cycle the way the boards send them — pressure feedback
of joint j on the SYNCs where (n + j) is a multiple of its divider, board i's heartbeat (i + 1)/N of a
period after boot — and gives the worst cycle, plus the worst case with every heartbeat in one cycle
(independent board clocks drift into that eventually; heartbeats have the lowest priority, so it delays
only them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from . import protocol as p
from .layout import BoardLayout

#: CAN FD data lengths (DLC 9..15 -> 12..64 bytes)
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def frame_bits(data_bytes: int) -> int:
    """Worst-case length in bits of a classic CAN frame with an 11-bit id, including stuff bits and IFS."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, not {data_bytes}")
    return 34 + 8 * data_bytes + 13 + (34 + 8 * data_bytes - 1) // 4


def fd_length(data_bytes: int) -> int:
    """The smallest CAN FD payload length that carries ``data_bytes`` (padding up to it)."""
    for n in FD_LENGTHS:
        if n >= data_bytes:
            return n
    raise ValueError(f"CAN FD carries at most 64 data bytes, not {data_bytes}")


def fd_frame_time_bits(data_bytes: int, nominal: int, data: int) -> float:
    """Worst-case duration of a CAN FD frame (11-bit id, bit-rate switch) in nominal bit times.

    Nominal phase: SOF, id, RRS, IDE, FDF, res, BRS (17 bits, up to 4 stuff bits), then CRC delimiter, ACK,
    ACK delimiter, EOF and intermission (13). Data phase: ESI, DLC, data with dynamic stuffing, the stuff
    count (4 + parity/fixed stuff 1), CRC-17 (<= 16 bytes) or CRC-21 with a fixed stuff bit every 4 bits."""
    n = fd_length(data_bytes)
    crc = 17 if n <= 16 else 21
    dyn = 5 + 8 * n
    data_bits = dyn + (dyn - 1) // 4 + 5 + crc + math.ceil(crc / 4)
    return 21 + 13 + data_bits * nominal / data


@dataclass(frozen=True)
class LoadItem:
    name: str
    frames_per_s: float
    bits_per_frame: float  # nominal bit times (an integer for classic frames)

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


def _bits(data_bytes: int, bitrate: int, fd_data_bitrate: int | None) -> float:
    if fd_data_bitrate is None:
        return frame_bits(data_bytes)
    return fd_frame_time_bits(data_bytes, bitrate, fd_data_bitrate)


def bus_load(layout: BoardLayout, rate_hz: float, bitrate: int, fd_data_bitrate: int | None = None) -> BusLoad:
    """Cyclic worst-case load: SYNC + valve commands + encoder at the loop rate, pressure feedback at
    rate / feedback_divider per board, heartbeats of every board at the heartbeat period. With
    ``fd_data_bitrate`` the PDOs are CAN FD frames with bit-rate switch (SYNC, heartbeats stay classic)."""
    n_valve = len(layout.valve)
    fd = fd_data_bitrate
    items = (
        LoadItem("SYNC", rate_hz, frame_bits(p.SYNC_DLC)),
        LoadItem("VALVE_CMD", rate_hz * n_valve, _bits(p.VALVE_CMD_DLC, bitrate, fd)),
        LoadItem("PRESSURE_FB", sum(rate_hz / v.feedback_divider for v in layout.valve),
                 _bits(p.PRESSURE_FB_DLC, bitrate, fd)),
        LoadItem("ENCODER_FB", rate_hz, _bits(p.ENCODER_FB_DLC, bitrate, fd)),
        LoadItem("HEARTBEAT", (n_valve + 1) / layout.heartbeat_period_s, frame_bits(p.HEARTBEAT_DLC)),
    )
    return BusLoad(bitrate=bitrate, rate_hz=rate_hz, items=items)


def max_rate_hz(layout: BoardLayout, bitrate: int, budget: float, fd_data_bitrate: int | None = None) -> float:
    """The highest loop rate whose worst-case load stays within ``budget`` (load is affine in the rate)."""
    hb = bus_load(layout, 0.0, bitrate, fd_data_bitrate).bits_per_s
    per_hz = bus_load(layout, 1.0, bitrate, fd_data_bitrate).bits_per_s - hb
    return max(0.0, (budget * bitrate - hb) / per_hz)


@dataclass(frozen=True)
class CycleSchedule:
    """Bits per control cycle, cycle by cycle, against what one period carries."""

    capacity_bits: float  # bitrate / rate: what one period holds
    cycle_bits: tuple[float, ...]  # every cycle of the simulated window (heartbeats staggered, dividers phased)
    cyclic_max_bits: float  # the worst cycle without heartbeats
    heartbeat_bits: float  # one heartbeat
    n_heartbeats: int

    @property
    def worst_bits(self) -> float:
        return max(self.cycle_bits)

    @property
    def worst_coincident_bits(self) -> float:
        """The worst cycle if every heartbeat fell into it (drifting independent board clocks)."""
        return self.cyclic_max_bits + self.n_heartbeats * self.heartbeat_bits

    @property
    def fits(self) -> bool:
        return self.worst_bits <= self.capacity_bits


def cycle_schedule(layout: BoardLayout, rate_hz: float, bitrate: int,
                   fd_data_bitrate: int | None = None) -> CycleSchedule:
    """Every cycle's bits over a window of the dividers' common multiple and two heartbeat periods."""
    fd = fd_data_bitrate
    period = 1.0 / rate_hz
    base = frame_bits(p.SYNC_DLC) + len(layout.valve) * _bits(p.VALVE_CMD_DLC, bitrate, fd) \
        + _bits(p.ENCODER_FB_DLC, bitrate, fd)
    pfb = _bits(p.PRESSURE_FB_DLC, bitrate, fd)
    hb = frame_bits(p.HEARTBEAT_DLC)
    lcm = math.lcm(*(v.feedback_divider for v in layout.valve))
    n_cycles = max(lcm, math.ceil(2.0 * layout.heartbeat_period_s / period))
    n_cycles = min(200_000, math.ceil(n_cycles / lcm) * lcm)
    nodes = len(layout.valve) + 1
    hb_in = [0] * n_cycles
    for i in range(nodes):
        t = layout.heartbeat_period_s * (i + 1) / nodes
        while t < n_cycles * period:
            hb_in[min(n_cycles - 1, int(t / period))] += 1
            t += layout.heartbeat_period_s
    bits = []
    cyclic_max = 0.0
    for n in range(1, n_cycles + 1):  # n: SYNCs since START (the boards' phase count)
        c = base + pfb * sum(1 for v in layout.valve if (n + v.joint) % v.feedback_divider == 0)
        cyclic_max = max(cyclic_max, c)
        bits.append(c + hb * hb_in[n - 1])
    return CycleSchedule(bitrate * period, tuple(bits), cyclic_max, hb, nodes)
