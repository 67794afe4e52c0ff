"""Controller-side proxy of the valve/pressure boards and the encoder board on one CAN bus.

:class:`BoardLink` is what the real-time loop talks to: it sends SYNC, setpoints and NMT commands and,
on :meth:`BoardLink.poll`, drains every received frame without blocking, validates it (id, length, CRC,
sequence, SYNC echo, protocol version) and keeps only the newest valid feedback, stamped with the caller's
clock and with the time of the SYNC it answers. A bad frame is counted by reason in
:attr:`BoardLink.counters` and dropped; nothing raises into the loop.

Feedback answers a SYNC and says which (the SYNC echo). A reply to the newest SYNC or the one before it is
on time (the service sends SYNC at the start of a cycle, so that is "arrived within one period"); a reply
to an older SYNC is late — counted (``late_reply``, and the cycles it was late in ``late_reply_cycles``)
and not used as fresh. A reply echoing a SYNC this link never sent is ``unsolicited_reply``.

Time is always passed in (``now``, seconds on the caller's clock) so the same code runs on wall-clock
time and in lock-step simulated time.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import can

from . import protocol as p
from .codec import EmcyCodec, EncoderFbCodec, HeartbeatCodec, NmtCodec, PressureFbCodec, SyncCodec, ValveCmdCodec
from .e2e import CRC8_TABLE, is_protocol1
from .layout import BoardLayout

log = logging.getLogger(__name__)

#: every key of :attr:`BoardLink.counters`; the first group are reasons a received frame was dropped
DROP_REASONS = ("crc", "counter_repeat", "unexpected_id", "wrong_length", "error_frame", "late_reply",
                "unsolicited_reply", "bad_sync_echo", "protocol_version")
EVENTS = ("rx_ok", "counter_jump", "lost_frames", "stale_encoder", "stale_pressure", "heartbeat_lost",
          "fault_frames", "emcy_reset", "late_reply_cycles", "tx_error", "rx_error")


class EncoderReading(NamedTuple):
    q: tuple[float, float, float]  # rad; a joint whose sensor failed keeps its last good value
    rx_time: float  # caller's clock at the poll that accepted it
    status: int  # protocol.STATUS_* bits (STATUS_SENSOR_FAULT: some joint sent the fault value)
    sync: int = 0  # the SYNC counter it answers (1..240)
    sample_time: float = math.nan  # caller's clock when that SYNC went out (the sampling instant)


class PressureReading(NamedTuple):
    p_ag_bar: float
    p_ant_bar: float
    rx_time: float
    status: int
    sync: int = 0
    sample_time: float = math.nan


@dataclass(frozen=True)
class FaultEvent:
    node_id: int
    error_code: int  # softarm protocol.ErrorCode
    state: int
    detail: int
    rx_time: float
    emcy_code: int = 0  # CiA 301 emergency error code
    error_register: int = 0


@dataclass
class BoardStatus:
    """What the heartbeats of one board said last; ``alive`` is re-evaluated on every poll."""

    node_id: int
    state: int | None = None  # protocol.BoardState value, None before the first heartbeat
    error_code: int = 0
    last_seen: float = -math.inf
    alive: bool = False
    last_fault: FaultEvent | None = None
    nmt_state: int | None = None  # CiA 301 NMT state of the heartbeat's byte 0
    protocol_version: int = p.PROTOCOL_VERSION  # what its heartbeats say it speaks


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

    __slots__ = ("kind", "index", "node_id", "seed", "dlc", "crc_pos", "step", "unpack", "last_counter",
                 "last_rx")

    def __init__(self, kind: int, index: int, node_id: int, seed: int, dlc: int, crc_pos: int, step: int,
                 unpack: Callable[[bytes | bytearray], tuple[int, ...]]) -> None:
        self.kind, self.index, self.node_id, self.seed, self.dlc = kind, index, node_id, seed, dlc
        self.crc_pos = crc_pos  # -1: not CRC-protected (heartbeat)
        self.step = step  # SYNCs between two replies (the feedback divider)
        self.unpack = unpack
        self.last_counter = -1
        self.last_rx = -math.inf


@dataclass
class _Tx:
    codec: ValveCmdCodec
    safe: tuple[float, float]
    counter: int = field(default=0)


def install_kernel_filters(bus: can.BusABC, ids: Iterable[int]) -> bool:
    """On socketcan, accept only ``ids`` (11-bit) in the kernel (CAN_RAW_FILTER), so frames of other nodes on
    the bus never wake the loop or cost it a system call; error frames still arrive (CAN_RAW_ERR_FILTER is
    separate). Other interfaces filter in python-can's software path on every frame — slower than the
    link's own id lookup — so they are left unfiltered. True when kernel filters are in place."""
    if type(bus).__name__ != "SocketcanBus":
        return False
    bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in sorted(ids)])
    return True


class BoardLink:
    """The boards of one :class:`~drivers.can.layout.BoardLayout`, seen from the controller.

    Typical cycle (the service's): ``send_sync(now)`` on the cycle's deadline; ``poll(now)``; read
    :attr:`encoder` / :attr:`pressure` (check :meth:`feedback_fresh`); compute; ``send_setpoints(...)``.
    Start the boards with ``send_nmt(NmtCommand.START)``.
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
        self._sync_counter = 0  # 0 = no SYNC sent yet; then 1..240
        self._sync_t = [math.nan] * (p.SYNC_MODULO + 1)  # caller's clock of the last SYNC of each counter
        self._sync_sent = [False] * (p.SYNC_MODULO + 1)
        self._last_sync_t = -math.inf
        self._sync_resumed_t = -math.inf  # feedback is not "late" for time the caller sent no SYNC
        self._q_good = [0.0] * 3  # last valid angle per joint (held while that joint's sensor reports a fault)
        self._nmt = NmtCodec()
        self._sync = SyncCodec()
        self._fd = layout.can_fd
        self._tx = [_Tx(ValveCmdCodec(v.node_id), v.safe_pressure_bar) for v in layout.valve_by_joint]
        self._rx: dict[int, _Rx] = {}
        for j, v in enumerate(layout.valve_by_joint):
            self._add(PressureFbCodec(v.node_id), _KIND_PRESSURE, j, v.feedback_divider)
        self._add(EncoderFbCodec(layout.encoder_node_id), _KIND_ENCODER, 0, 1)
        for node in layout.node_ids:
            hb = HeartbeatCodec(node)
            self._rx[hb.can_id] = _Rx(_KIND_HEARTBEAT, node, node, 0, hb.dlc, -1, 0, hb._st.unpack)
            self._add(EmcyCodec(node), _KIND_EMCY, node, 0)
        self.kernel_filtered = install_kernel_filters(bus, self._rx)
        self._send_many = getattr(bus, "send_many", None)  # several frames per system call (udp_hub)

    def _add(self, codec: PressureFbCodec | EncoderFbCodec | EmcyCodec, kind: int, index: int, step: int) -> None:
        self._rx[codec.can_id] = _Rx(kind, index, codec.node_id, codec.seed, codec.dlc, codec.crc_pos, step,
                                     codec._st.unpack)

    # ------------------------------------------------------------------ sending
    @property
    def sync_counter(self) -> int:
        """Counter of the newest SYNC sent (1..240; 0 before the first)."""
        return self._sync_counter

    def send_sync(self, now: float | None = None) -> int:
        """SYNC: the boards sample and answer with feedback echoing its counter; returns the counter.

        With ``now`` (the caller's clock, as for :meth:`poll`): the readings answering it carry ``now`` as
        their ``sample_time``; after a gap of more than a quarter of the feedback timeout since the previous
        SYNC — the caller itself stalled, so the boards had nothing to answer — feedback ages count from
        this SYNC, not from the last answer before the gap. A silent board is still found within the
        timeout as long as SYNCs keep going out.
        """
        if now is not None:
            if now - self._last_sync_t > 0.25 * self._timeout:
                self._sync_resumed_t = now
            self._last_sync_t = now
        k = p.sync_next(self._sync_counter)
        self._sync_counter = k
        self._sync_t[k] = math.nan if now is None else now
        self._sync_sent[k] = True
        self._send(p.SYNC_ID, self._sync.encode(k))
        return k

    def send_setpoints(self, p_ag_bar: Sequence[float], p_ant_bar: Sequence[float]) -> None:
        """One VALVE_CMD per valve board, indexed by joint. Values saturate to 0..6.5535 bar; a NaN
        setpoint is replaced by that board's safe pressure. On a bus that can hand several frames to the
        kernel at once (``send_many``: the udp_hub) they go in one system call; elsewhere one each."""
        fd = self._fd
        msgs = []
        for j, tx in enumerate(self._tx):
            a, b = p_ag_bar[j], p_ant_bar[j]
            if a != a:
                a = tx.safe[0]
            if b != b:
                b = tx.safe[1]
            tx.counter = (tx.counter + 1) & 0xFF
            msgs.append(can.Message(arbitration_id=tx.codec.can_id, data=tx.codec.encode(tx.counter, a, b),
                                    is_extended_id=False, is_fd=fd, bitrate_switch=fd))
        many = self._send_many
        if many is not None:
            try:
                many(msgs)
            except (can.CanError, OSError):
                self.counters["tx_error"] += len(msgs)
            return
        for m in msgs:
            try:
                self.bus.send(m)
            except (can.CanError, OSError):
                self.counters["tx_error"] += 1

    def send_safe_stop(self) -> None:
        """The clean stop: every board's safe pressures, then NMT STOP to all (boards stop their watchdog)."""
        self.send_setpoints([t.safe[0] for t in self._tx], [t.safe[1] for t in self._tx])
        self.send_nmt(p.NmtCommand.STOP)

    def send_nmt(self, command: p.NmtCommand | int, node: int = 0) -> None:
        """NMT command to ``node`` (0 = every board)."""
        self._send(p.NMT_ID, self._nmt.encode(int(command), node))

    def _send(self, can_id: int, data: bytes | bytearray, fd: bool = False) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False, is_fd=fd,
                                      bitrate_switch=fd))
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
            if rx is None or msg.is_extended_id or msg.is_remote_frame or (msg.is_fd and not (
                    self._fd and rx.kind in (_KIND_ENCODER, _KIND_PRESSURE))):
                counters["unexpected_id"] += 1  # FD only for the cyclic feedback, and only on an FD bus
                continue
            data = msg.data
            if len(data) != rx.dlc:
                counters["wrong_length"] += 1
                continue
            kind = rx.kind
            if kind == _KIND_HEARTBEAT:
                if self._on_heartbeat(rx, data, now):
                    accepted += 1
                continue
            pos = rx.crc_pos
            state = rx.seed
            for i in range(rx.dlc):
                if i != pos:
                    state = table[state ^ data[i]]
            if state ^ 0xFF != data[pos]:
                counters["crc"] += 1
                continue
            f = rx.unpack(data)
            if kind == _KIND_EMCY:
                self._on_emcy(rx.node_id, f, now)
                accepted += 1
                continue
            echo = data[1]
            if not self._echo_ok(rx, echo, now, resync_before):
                continue
            if kind == _KIND_ENCODER:
                sc, fault, qg = p.Q_SCALE, p.Q_FAULT_RAW, self._q_good
                status = 0
                for j in range(3):
                    raw = f[2 + j]
                    if raw == fault:
                        status = p.STATUS_SENSOR_FAULT
                    else:
                        qg[j] = raw * sc
                self.encoder = EncoderReading((qg[0], qg[1], qg[2]), now, status, echo, self._sync_t[echo])
                self._stale_enc = False
            else:
                sc = p.P_MEAS_SCALE
                self.pressure[rx.index] = PressureReading(f[3] * sc, f[4] * sc, now, f[2] & 0x07, echo,
                                                          self._sync_t[echo])
                self._stale_p[rx.index] = False
            accepted += 1
        counters["rx_ok"] += accepted
        self._check_timeouts(now)
        return accepted

    def _echo_ok(self, rx: _Rx, echo: int, now: float, resync_before: float) -> bool:
        """Sequence and timeliness of a feedback frame by its SYNC echo (counted by reason when not ok)."""
        counters = self.counters
        if not 1 <= echo <= p.SYNC_MODULO:
            counters["bad_sync_echo"] += 1
            return False
        if echo == rx.last_counter and rx.last_rx >= resync_before:
            rx.last_rx = now
            counters["counter_repeat"] += 1  # the same SYNC answered twice, or a frozen board
            return False
        k = self._sync_counter
        if k == 0 or not self._sync_sent[echo]:
            counters["unsolicited_reply"] += 1
            return False
        late = p.sync_delta(echo, k)
        if late > 1:
            counters["late_reply"] += 1
            counters["late_reply_cycles"] += late - 1
            # not lost, only late: the next on-time reply is in sequence — but only an echo between the last
            # accepted one and the newest SYNC is a late reply; one "ahead" of the newest SYNC (a forged frame,
            # a random payload whose CRC passed) would put the last counter in the future and make every real
            # reply after it look old until the feedback times out
            if late < p.SYNC_MODULO // 2 and (rx.last_counter < 0 or
                                              p.sync_delta(rx.last_counter, echo) < p.sync_delta(rx.last_counter, k)):
                rx.last_counter = echo
            return False
        if rx.last_counter >= 0 and rx.last_rx >= resync_before:
            d = p.sync_delta(rx.last_counter, echo)
            if d >= p.SYNC_MODULO // 2:  # older than the last accepted reply: out of order, so late
                counters["late_reply"] += 1
                return False
            missed = d // rx.step - 1 if rx.step > 0 else 0
            if missed > 0:
                counters["counter_jump"] += 1
                counters["lost_frames"] += missed
        rx.last_counter = echo
        rx.last_rx = now
        return True

    def _on_heartbeat(self, rx: _Rx, data: bytes | bytearray, now: float) -> bool:
        nmt, state, error, version = rx.unpack(data)
        b = self.boards[rx.node_id]
        if version != p.PROTOCOL_VERSION:
            seen = 1 if is_protocol1(p.HEARTBEAT_BASE + rx.node_id, data) else version
            if b.protocol_version != seen:
                log.warning("board %d speaks protocol %d, this controller %d: refused", rx.node_id, seen,
                            p.PROTOCOL_VERSION)
            self.counters["protocol_version"] += 1
            b.protocol_version = seen
            b.state, b.error_code, b.nmt_state = p.BoardState.FAULT, p.ErrorCode.PROTOCOL_VERSION, None
            b.last_seen, b.alive = now, True
            return False
        b.protocol_version = version
        if state == p.BoardState.INIT:  # boot-up: the board's counters restart
            for r in self._rx.values():
                if r.node_id == rx.node_id:
                    r.last_counter = -1
        b.state, b.error_code, b.nmt_state, b.last_seen, b.alive = state, error, nmt & 0x7F, now, True
        return True

    def _on_emcy(self, node: int, f: tuple[int, ...], now: float) -> None:
        eec, reg, err, state, detail, _crc = f
        if eec == 0:  # CiA 301 error reset
            self.counters["emcy_reset"] += 1
            return
        ev = FaultEvent(node, err, state, detail, now, eec, reg)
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
