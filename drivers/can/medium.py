"""The CAN wire as a model: one frame at a time at the bit rate, arbitration by id, bit errors, drops.

:class:`BusMedium` is what :class:`~drivers.can.udp_hub.CanHub` runs its frames through (docs/can-protocol.md
"udp_hub"). Each frame occupies the bus for its worst-case length (classic: :func:`~drivers.can.busload.
frame_bits` with worst-case stuffing; FD: :func:`~drivers.can.busload.fd_frame_time_bits`); while one is
on the wire the others wait, and when the bus falls idle every waiting frame competes — the lowest id
(standard before extended at equal base id, as the IDE bit decides) wins, as in CAN's bitwise arbitration.
A frame classic CAN cannot carry (more than 8 data bytes without FD; FD on a classic medium; a length no FD
DLC encodes) is refused. With ``bit_error_rate`` each frame is corrupted with probability
1 − (1 − ber)^bits: the bus carries the broken frame up to the error plus an error frame, and the frame
competes again (automatic retransmission). Every refusal and drop is counted by reason.

Time is passed in (seconds, any monotonic clock), so the model runs the same in a test and in the hub.
"""

from __future__ import annotations

import random
from dataclasses import asdict, dataclass
from typing import Generic, TypeVar

from .busload import FD_LENGTHS, fd_frame_time_bits, frame_bits

T = TypeVar("T")
ERROR_FRAME_BITS = 6 + 8 + 3  # error flag, error delimiter, intermission (an overlapping flag can be up to 12)
QUEUE_LIMIT = 4096


@dataclass
class MediumCounters:
    frames_on_wire: int = 0  # frames delivered whole
    refused_too_long: int = 0  # > 8 data bytes on classic CAN
    refused_fd: int = 0  # FD frame on a classic medium, or a length no FD DLC has
    dropped_queue_full: int = 0
    bit_errors: int = 0  # corrupted transmissions (each retransmitted)
    max_queue: int = 0  # most frames waiting for the bus at once
    busy_s: float = 0.0  # bus time used (frames + error frames)


@dataclass
class _Pending(Generic[T]):
    key: tuple[int, int]  # (arbitration key, arrival order)
    arrival: float
    bits: float
    item: T


class BusMedium(Generic[T]):
    """Frames in, frames out in bus order at bus time. ``item`` is whatever the caller delivers."""

    def __init__(self, bitrate: int, *, fd_data_bitrate: int | None = None, bit_error_rate: float = 0.0,
                 seed: int | None = None, queue_limit: int = QUEUE_LIMIT) -> None:
        if bitrate <= 0:
            raise ValueError(f"bit rate {bitrate}: must be positive")
        if not 0.0 <= bit_error_rate < 1.0:
            raise ValueError(f"bit error rate {bit_error_rate}: must be in [0, 1)")
        self.bitrate = bitrate
        self.fd_data_bitrate = fd_data_bitrate
        self.ber = bit_error_rate
        self.rng = random.Random(seed)
        self.queue_limit = queue_limit
        self.counters = MediumCounters()
        self._pending: list[_Pending[T]] = []
        self._seq = 0
        self._current: _Pending[T] | None = None
        self._end = 0.0  # when the frame (or error frame) on the wire ends
        self._deliver_current = False
        self._free_at = -1.0

    def refusal(self, n_data: int, *, fd: bool, extended: bool = False) -> str | None:
        """Why this medium cannot carry such a frame (a counter name), or None."""
        if fd:
            if self.fd_data_bitrate is None or n_data not in FD_LENGTHS:
                return "refused_fd"
        elif n_data > 8:
            return "refused_too_long"
        return None

    def frame_time_bits(self, n_data: int, *, fd: bool, extended: bool = False) -> float:
        """Worst-case length in nominal bit times (an extended id adds 20 arbitration bits + stuffing)."""
        if fd and self.fd_data_bitrate is not None:
            bits = fd_frame_time_bits(n_data, self.bitrate, self.fd_data_bitrate)
        else:
            bits = float(frame_bits(min(n_data, 8)))
        return bits + (25.0 if extended else 0.0)

    def submit(self, can_id: int, n_data: int, item: T, now: float, *, fd: bool = False,
               extended: bool = False) -> str | None:
        """Queue a frame that arrived at ``now``; returns the counter name if it was refused or dropped."""
        why = self.refusal(n_data, fd=fd, extended=extended)
        if why is None and len(self._pending) >= self.queue_limit:
            why = "dropped_queue_full"
        if why is not None:
            setattr(self.counters, why, getattr(self.counters, why) + 1)
            return why
        # arbitration: base id first (11 bits), then standard before extended (RTR/SRR, IDE), then the
        # extended id's low 18 bits
        key = ((can_id >> 18) << 19 | 1 << 18 | (can_id & 0x3FFFF)) if extended else can_id << 19
        self._seq += 1
        self._pending.append(_Pending((key, self._seq), now,
                                      self.frame_time_bits(n_data, fd=fd, extended=extended), item))
        if len(self._pending) > self.counters.max_queue:
            self.counters.max_queue = len(self._pending)
        return None

    @property
    def waiting(self) -> int:
        return len(self._pending) + (1 if self._current is not None else 0)

    def next_event(self) -> float | None:
        """When :meth:`due` next has something to do (None: nothing on the wire or waiting)."""
        if self._current is not None:
            return self._end
        if self._pending:
            return max(self._free_at, min(p.arrival for p in self._pending))
        return None

    def due(self, now: float, early: float = 0.0) -> list[tuple[float, T]]:
        """Advance the wire to ``now``; ``(end of its last bit, item)`` of every frame that passed, in bus
        order (the time is the model's, on the caller's clock). ``early``: also hand out a frame whose end
        is at most this far ahead (a caller that would otherwise sleep that short; the model's clock and so
        the rate and the order stay exact)."""
        out: list[tuple[float, T]] = []
        now += early
        while True:
            if self._current is not None:
                if now < self._end:
                    return out
                if self._deliver_current:
                    out.append((self._end, self._current.item))
                    self.counters.frames_on_wire += 1
                else:
                    self._pending.append(self._current)  # corrupted: retransmitted, competes again
                self._free_at = self._end
                self._current = None
            if not self._pending:
                return out
            first = min(p.arrival for p in self._pending)
            start = max(self._free_at, first)
            if start > now:
                return out
            # every frame waiting when the bus falls idle competes; the lowest key wins
            win = min((p for p in self._pending if p.arrival <= start), key=lambda p: p.key)
            self._pending.remove(win)
            dur_bits = win.bits
            ok = True
            if self.ber > 0.0 and self.rng.random() >= (1.0 - self.ber) ** win.bits:
                ok = False
                self.counters.bit_errors += 1
                dur_bits = self.rng.uniform(1.0, win.bits) + ERROR_FRAME_BITS
            self._current, self._deliver_current = win, ok
            self._end = start + dur_bits / self.bitrate
            self.counters.busy_s += dur_bits / self.bitrate

    def stats(self) -> dict[str, float]:
        return {**asdict(self.counters), "waiting": self.waiting}
