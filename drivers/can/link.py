"""Controller-side proxy of the valve/pressure boards and the encoder board on one CAN bus.

:class:`BoardLink` is what the real-time loop talks to: it sends SYNC, setpoints and NMT commands and,
on :meth:`BoardLink.poll`, drains every received frame without blocking, validates it (id, length, CRC,
rolling counter) and keeps only the newest valid feedback, stamped with the caller's clock. A bad frame
is counted by reason in :attr:`BoardLink.counters` and dropped; nothing raises into the loop.

Time is always passed in (``now``, seconds on the caller's clock) so the same code runs on wall-clock
time and in lock-step simulated time.
"""

from __future__ import annotations

import contextlib
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import can

from . import protocol as p
from .codec import EmcyCodec, EncoderFbCodec, HeartbeatCodec, NmtCodec, PressureFbCodec, ValveCmdCodec
from .e2e import CRC8_TABLE
from .layout import BoardLayout

#: every key of :attr:`BoardLink.counters`; the first group are reasons a received frame was dropped
DROP_REASONS = ("crc", "counter_repeat", "unexpected_id", "wrong_length", "error_frame")
EVENTS = ("rx_ok", "counter_jump", "lost_frames", "stale_encoder", "stale_pressure", "heartbeat_lost",
          "fault_frames", "tx_error", "rx_error")


class EncoderReading(NamedTuple):
    q: tuple[float, float, float]  # rad
    rx_time: float  # caller's clock at the poll that accepted it
    status: int  # protocol.STATUS_* bits


class PressureReading(NamedTuple):
    p_ag_bar: float
    p_ant_bar: float
    rx_time: float
    status: int


@dataclass(frozen=True)
class FaultEvent:
    node_id: int
    error_code: int
    state: int
    detail: int
    rx_time: float


@dataclass
class BoardStatus:
    """What the heartbeats of one board said last; ``alive`` is re-evaluated on every poll."""

    node_id: int
    state: int | None = None  # protocol.BoardState value, None before the first heartbeat
    error_code: int = 0
    last_seen: float = -math.inf
    alive: bool = False
    last_fault: FaultEvent | None = None


@dataclass
class BusHealth:
    """Controller errors seen as error frames (socketcan error classes) or via the interface's state."""

    bus_off: bool = False
    error_passive: bool = False
    error_warning: bool = False
    interface_state: str = "ACTIVE"  # can.BusState name where the interface exposes one
    last_error_time: float = -math.inf

    @property
    def ok(self) -> bool:
        return not self.bus_off and self.interface_state != "ERROR"


# socketcan error-frame classes (linux/can/error.h)
_ERR_CRTL, _ERR_BUSOFF, _ERR_RESTARTED = 0x004, 0x040, 0x100
_CRTL_WARNING, _CRTL_PASSIVE, _CRTL_ACTIVE = 0x0C, 0x30, 0x40

_KIND_PRESSURE, _KIND_ENCODER, _KIND_HEARTBEAT, _KIND_EMCY = range(4)


class _Rx:
    """Precompiled receive entry of one frame id."""

    __slots__ = ("kind", "index", "node_id", "seed", "dlc", "unpack", "last_counter", "last_rx")

    def __init__(self, kind: int, index: int, node_id: int, seed: int, dlc: int,
                 unpack: Callable[[bytes | bytearray], tuple[int, ...]]) -> None:
        self.kind, self.index, self.node_id, self.seed, self.dlc = kind, index, node_id, seed, dlc
        self.unpack = unpack
        self.last_counter = -1
        self.last_rx = -math.inf


@dataclass
class _Tx:
    codec: ValveCmdCodec
    safe: tuple[float, float]
    counter: int = field(default=0)


class BoardLink:
    """The boards of one :class:`~drivers.can.layout.BoardLayout`, seen from the controller.

    Typical cycle: ``poll(now)``; read :attr:`encoder` / :attr:`pressure` (check :meth:`feedback_fresh`);
    ``send_setpoints(...)``; ``send_sync()``. Start the boards with ``send_nmt(NmtCommand.START)``.
    """

    STATE_POLL_S = 0.1  # how often the interface's bus state is read (can be an ioctl)

    def __init__(self, bus: can.BusABC, layout: BoardLayout, *, fault_history: int = 64) -> None:
        self.bus = bus
        self.layout = layout
        n = layout.n_joints
        self.encoder: EncoderReading | None = None
        self.pressure: list[PressureReading | None] = [None] * n
        self.boards: dict[int, BoardStatus] = {i: BoardStatus(i) for i in layout.node_ids}
        self.faults: deque[FaultEvent] = deque(maxlen=fault_history)
        self.health = BusHealth()
        self.counters: dict[str, int] = dict.fromkeys(DROP_REASONS + EVENTS, 0)
        self._timeout = layout.feedback_timeout_s
        self._hb_timeout = layout.heartbeat_timeout_s
        self._stale_enc = False
        self._stale_p = [False] * n
        self._next_state_poll = -math.inf
        self._sync_counter = 0
        self._last_sync_t = -math.inf
        self._sync_resumed_t = -math.inf  # feedback is not "late" for time the caller sent no SYNC
        self._nmt = NmtCodec()
        self._tx = [_Tx(ValveCmdCodec(v.node_id), v.safe_pressure_bar) for v in layout.valve_by_joint]
        self._rx: dict[int, _Rx] = {}
        for j, v in enumerate(layout.valve_by_joint):
            self._add(PressureFbCodec(v.node_id), _KIND_PRESSURE, j)
        self._add(EncoderFbCodec(layout.encoder_node_id), _KIND_ENCODER, 0)
        for node in layout.node_ids:
            self._add(HeartbeatCodec(node), _KIND_HEARTBEAT, node)
            self._add(EmcyCodec(node), _KIND_EMCY, node)

    def _add(self, codec: PressureFbCodec | EncoderFbCodec | HeartbeatCodec | EmcyCodec, kind: int,
             index: int) -> None:
        self._rx[codec.can_id] = _Rx(kind, index, codec.node_id, codec.seed, codec.dlc, codec._st.unpack)

    # ------------------------------------------------------------------ sending
    def send_sync(self, now: float | None = None) -> None:
        """SYNC: the boards sample and answer with feedback (encoder every SYNC, pressures every N-th).

        With ``now`` (the caller's clock, as for :meth:`poll`): after a gap of more than a quarter of the
        feedback timeout since the previous SYNC — the caller itself stalled, so the boards had nothing to
        answer — feedback ages count from this SYNC, not from the last answer before the gap. A silent
        board is still found within the timeout as long as SYNCs keep going out.
        """
        if now is not None:
            if now - self._last_sync_t > 0.25 * self._timeout:
                self._sync_resumed_t = now
            self._last_sync_t = now
        self._sync_counter = (self._sync_counter + 1) & 0xFF
        self._send(p.SYNC_ID, bytes((self._sync_counter,)))

    def send_setpoints(self, p_ag_bar: Sequence[float], p_ant_bar: Sequence[float]) -> None:
        """One VALVE_CMD per valve board, indexed by joint. Values saturate to 0..6.5535 bar; a NaN
        setpoint is replaced by that board's safe pressure."""
        for j, tx in enumerate(self._tx):
            a, b = p_ag_bar[j], p_ant_bar[j]
            if a != a:
                a = tx.safe[0]
            if b != b:
                b = tx.safe[1]
            tx.counter = (tx.counter + 1) & 0x0F
            self._send(tx.codec.can_id, tx.codec.encode(tx.counter, a, b))

    def send_nmt(self, command: p.NmtCommand | int, node: int = 0) -> None:
        """NMT command to ``node`` (0 = every board)."""
        self._send(p.NMT_ID, self._nmt.encode(int(command), node))

    def _send(self, can_id: int, data: bytes | bytearray) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        except (can.CanError, OSError):
            self.counters["tx_error"] += 1

    # ------------------------------------------------------------------ receiving
    def poll(self, now: float) -> int:
        """Drain every pending frame without blocking; returns how many valid frames were accepted."""
        recv = self.bus.recv
        rxmap = self._rx
        counters = self.counters
        table = CRC8_TABLE
        resync_before = now - self._timeout
        accepted = 0
        while True:
            try:
                msg = recv(0.0)
            except (can.CanError, OSError):
                counters["rx_error"] += 1
                break
            if msg is None:
                break
            if msg.is_error_frame:
                self._on_error_frame(msg, now)
                continue
            rx = rxmap.get(msg.arbitration_id)
            if rx is None or msg.is_extended_id or msg.is_remote_frame or msg.is_fd:
                counters["unexpected_id"] += 1
                continue
            data = msg.data
            if len(data) != rx.dlc:
                counters["wrong_length"] += 1
                continue
            state = rx.seed
            for i in range(1, rx.dlc):
                state = table[state ^ data[i]]
            if state ^ 0xFF != data[0]:
                counters["crc"] += 1
                continue
            c = data[1] & 0x0F
            if rx.kind == _KIND_HEARTBEAT and data[2] == p.BoardState.INIT:
                rx.last_counter = -1  # boot-up: the board's counters restart, never a "repeat"
            if rx.last_counter >= 0 and rx.last_rx >= resync_before:
                d = (c - rx.last_counter) & 0x0F
                rx.last_rx = now
                if d == 0:
                    counters["counter_repeat"] += 1
                    continue
                if d > 1:
                    counters["counter_jump"] += 1
                    counters["lost_frames"] += d - 1
            rx.last_counter = c
            rx.last_rx = now
            kind = rx.kind
            f = rx.unpack(data)
            if kind == _KIND_ENCODER:
                sc = p.Q_SCALE
                self.encoder = EncoderReading((f[2] * sc, f[3] * sc, f[4] * sc), now, (f[1] >> 4) & 0x07)
                self._stale_enc = False
            elif kind == _KIND_PRESSURE:
                sc = p.P_MEAS_SCALE
                self.pressure[rx.index] = PressureReading(f[2] * sc, f[3] * sc, now, (f[1] >> 4) & 0x07)
                self._stale_p[rx.index] = False
            elif kind == _KIND_HEARTBEAT:
                self._on_heartbeat(rx.node_id, f[2], f[3], now)
            else:
                self._on_emcy(rx.node_id, f[2], f[3], f[4], now)
            accepted += 1
        counters["rx_ok"] += accepted
        self._check_timeouts(now)
        return accepted

    def _on_heartbeat(self, node: int, state: int, error: int, now: float) -> None:
        b = self.boards[node]
        if state == p.BoardState.INIT:  # boot-up: the board's counters restart
            for rx in self._rx.values():
                if rx.node_id == node:
                    rx.last_counter = -1
        b.state, b.error_code, b.last_seen, b.alive = state, error, now, True

    def _on_emcy(self, node: int, error: int, state: int, detail: int, now: float) -> None:
        ev = FaultEvent(node, error, state, detail, now)
        self.faults.append(ev)
        self.boards[node].last_fault = ev
        self.counters["fault_frames"] += 1

    def _on_error_frame(self, msg: can.Message, now: float) -> None:
        self.counters["error_frame"] += 1
        h = self.health
        h.last_error_time = now
        cls = msg.arbitration_id
        if cls & _ERR_BUSOFF:
            h.bus_off = True
        if cls & _ERR_RESTARTED:
            h.bus_off = False
        if cls & _ERR_CRTL and len(msg.data) > 1:
            d1 = msg.data[1]
            if d1 & _CRTL_ACTIVE:
                h.error_passive = h.error_warning = False
            h.error_passive = h.error_passive or bool(d1 & _CRTL_PASSIVE)
            h.error_warning = h.error_warning or bool(d1 & _CRTL_WARNING)

    def _check_timeouts(self, now: float) -> None:
        t = self._timeout
        enc = self.encoder
        if not self._stale_enc and (enc is None or self._age(enc.rx_time, now) > t):
            self._stale_enc = True
            if enc is not None:
                self.counters["stale_encoder"] += 1
        for j, pr in enumerate(self.pressure):
            if not self._stale_p[j] and (pr is None or self._age(pr.rx_time, now) > t):
                self._stale_p[j] = True
                if pr is not None:
                    self.counters["stale_pressure"] += 1
        hb_limit = now - self._hb_timeout
        for b in self.boards.values():
            if b.alive and b.last_seen < hb_limit:
                b.alive = False
                self.counters["heartbeat_lost"] += 1
        if now >= self._next_state_poll:
            self._next_state_poll = now + self.STATE_POLL_S
            with contextlib.suppress(can.CanError, OSError, NotImplementedError, AttributeError):
                self.health.interface_state = self.bus.state.name

    # ------------------------------------------------------------------ queries
    def _age(self, rx_time: float, now: float) -> float:
        return now - max(rx_time, self._sync_resumed_t)

    def encoder_age(self, now: float) -> float:
        """Seconds the newest valid encoder frame is overdue-relevant old: since it arrived, or since SYNC
        resumed after the caller's own stall if that is later (see :meth:`send_sync`); inf before the first."""
        return math.inf if self.encoder is None else self._age(self.encoder.rx_time, now)

    def pressure_age(self, joint: int, now: float) -> float:
        pr = self.pressure[joint]
        return math.inf if pr is None else self._age(pr.rx_time, now)

    def feedback_fresh(self, now: float) -> bool:
        """Encoder and every joint's pressures are younger than ``feedback_timeout_s`` (ages as above)."""
        t = self._timeout
        if not self.encoder_age(now) <= t:
            return False
        return all(self.pressure_age(j, now) <= t for j in range(len(self.pressure)))

    def all_operational(self) -> bool:
        """Every board alive and in OPERATIONAL state."""
        return all(b.alive and b.state == p.BoardState.OPERATIONAL for b in self.boards.values())

    @property
    def drops(self) -> int:
        """Frames dropped for any reason so far."""
        return sum(self.counters[r] for r in DROP_REASONS)


__all__ = ["DROP_REASONS", "EVENTS", "BoardLink", "BoardStatus", "BusHealth", "EncoderReading", "FaultEvent",
           "PressureReading"]
