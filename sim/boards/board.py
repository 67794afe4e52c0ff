"""Simulated valve/pressure boards and encoder board speaking config/softarm.dbc on a python-can bus.

Each board behaves like the firmware we would want on the real ones (protocol version 2,
docs/can-protocol.md): CiA 301 lifecycle (boot-up heartbeat, PRE_OPERATIONAL until START), sampling on
SYNC with feedback that echoes the SYNC counter (pressures on every ``feedback_divider``-th SYNC, phased by
joint so the boards spread over the cycles), CiA 301 heartbeats on their own period (phases staggered by
board), E2E-checked valve commands, and a per-board watchdog that latches SAFE (valves to the safe
pressures, one EMCY frame) when no valid command arrived for ``watchdog_timeout_s``; only NMT START (which
sends the EMCY error reset) or a reset leaves SAFE. A command of protocol 1 is refused as PROTOCOL_VERSION.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can

from drivers.can import protocol as p
from drivers.can.codec import EmcyCodec, EncoderFbCodec, HeartbeatCodec, NmtCodec, PressureFbCodec, ValveCmdCodec
from drivers.can.e2e import crc_ok, is_protocol1
from drivers.can.layout import BoardLayout, ValveBoardSpec
from sim.plant.interface import PlantIO

#: board-side receive counters (what a real board would expose for diagnosis)
BOARD_COUNTERS = ("cmd_ok", "crc", "counter_repeat", "counter_jump", "wrong_length", "nmt", "sync",
                  "watchdog_trips", "protocol_version", "tx_error")


@dataclass
class BoardFaults:
    """Fault injection on one board's transmitter."""

    silent: bool = False  # sends nothing at all (still receives, so its watchdog still runs)
    bad_crc: bool = False  # every frame it sends carries a wrong CRC
    frozen_counter: bool = False  # its feedback keeps echoing the SYNC it answered when this was set


class _Board:
    def __init__(self, node_id: int) -> None:
        self.node_id = node_id
        self.state = p.BoardState.INIT
        self.error = p.ErrorCode.NONE
        self.faults = BoardFaults()
        self.hb = HeartbeatCodec(node_id)
        self.emcy = EmcyCodec(node_id)
        self.tx_counters: dict[int, int] = {}
        self.next_heartbeat = -math.inf
        self.heartbeat_phase = 1.0  # fraction of the heartbeat period from boot-up to its first heartbeat
        self.sync_echo = 0  # counter of the last SYNC (what its feedback echoes)
        self.own_sync = 0  # for SYNCs without a counter
        self.fb_id = -1  # its feedback PDO's id

    @property
    def sampling(self) -> bool:
        return self.state in (p.BoardState.OPERATIONAL, p.BoardState.SAFE)

    def echo(self, can_id: int) -> int:
        """The SYNC echo of a feedback frame on ``can_id``: the last SYNC's counter, or — with the
        frozen-counter fault — the one it answered when it froze."""
        c = self.tx_counters.get(can_id, -1)
        if not self.faults.frozen_counter or c < 0:
            c = self.sync_echo
            self.tx_counters[can_id] = c
        return c


class _ValveBoard(_Board):
    def __init__(self, spec: ValveBoardSpec) -> None:
        super().__init__(spec.node_id)
        self.spec = spec
        self.cmd = ValveCmdCodec(spec.node_id)
        self.fb = PressureFbCodec(spec.node_id)
        self.fb_id = self.fb.can_id
        self.setpoint: tuple[float, float] = spec.safe_pressure_bar
        self.last_cmd_time = -math.inf
        self.last_cmd_counter = -1
        self.cmd_error = False
        self.syncs = 0


class _EncoderBoard(_Board):
    def __init__(self, node_id: int) -> None:
        super().__init__(node_id)
        self.fb = EncoderFbCodec(node_id)
        self.fb_id = self.fb.can_id


class SimBoards:
    """All boards of ``layout`` on ``bus``, backed by ``plant``.

    Call :meth:`process` often (every control cycle in lock-step, or whenever a frame arrives in real
    time); ``now`` is the boards' clock in seconds (the plant's time in lock-step).
    """

    def __init__(self, bus: can.BusABC, plant: PlantIO, layout: BoardLayout) -> None:
        self.bus = bus
        self.plant = plant
        self.layout = layout
        self.valves = [_ValveBoard(v) for v in layout.valve_by_joint]
        self.encoder = _EncoderBoard(layout.encoder_node_id)
        self._boards: dict[int, _Board] = {b.node_id: b for b in [*self.valves, self.encoder]}
        self._by_cmd_id = {v.cmd.can_id: v for v in self.valves}
        self._nmt = NmtCodec()
        self.counters: dict[str, int] = dict.fromkeys(BOARD_COUNTERS, 0)
        self._booted = False
        self._batch: list[can.Message] | None = None  # answers to one SYNC, sent together
        n = len(self._boards)
        for i, bd in enumerate(self._boards.values()):
            bd.heartbeat_phase = (i + 1) / n  # staggered: heartbeats of different boards fall in different cycles
        for v in self.valves:
            self._apply(v, v.spec.safe_pressure_bar)

    # ------------------------------------------------------------------ public
    def process(self, now: float) -> int:
        """Handle every pending frame, then heartbeats and watchdogs; returns the frames handled."""
        if not self._booted:
            self._booted = True
            for b in self._boards.values():
                self._boot(b, now)
        n = 0
        while True:
            try:
                msg = self.bus.recv(0.0)
            except (can.CanError, OSError):
                break
            if msg is None:
                break
            self.handle(msg, now)
            n += 1
        self.tick(now)
        return n

    def handle(self, msg: can.Message, now: float) -> None:
        """One received frame (for callers that block on ``bus.recv`` themselves)."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        if msg.is_fd and not (self.layout.can_fd and msg.arbitration_id in self._by_cmd_id):
            return  # CAN FD only for the valve commands, and only on an FD bus
        cid = msg.arbitration_id
        if cid == p.SYNC_ID:
            if len(msg.data) == p.SYNC_DLC and 1 <= msg.data[0] <= p.SYNC_MODULO:
                self._on_sync(now, msg.data[0])
            elif len(msg.data) == 0:  # CiA 301 SYNC without counter: echo a counter of its own
                self._on_sync(now, None)
        elif cid == p.NMT_ID:
            if len(msg.data) == p.NMT_DLC:
                cmd, node = self._nmt.decode(msg.data)
                self._on_nmt(cmd, node, now)
        else:
            v = self._by_cmd_id.get(cid)
            if v is not None:
                self._on_command(v, msg.data, now)

    def tick(self, now: float) -> None:
        """Heartbeats due and watchdogs (called by :meth:`process`)."""
        period = self.layout.heartbeat_period_s
        wd = self.layout.watchdog_timeout_s
        for v in self.valves:
            if v.state == p.BoardState.OPERATIONAL and now - v.last_cmd_time > wd:
                self._trip(v, now)
        for b in self._boards.values():
            if now >= b.next_heartbeat:
                b.next_heartbeat = now + period if b.next_heartbeat == -math.inf else b.next_heartbeat + period
                if b.next_heartbeat <= now:  # late by more than a period: skip ahead, never burst
                    b.next_heartbeat = now + period
                self._heartbeat(b)

    def next_deadline(self) -> float:
        """The earliest time a heartbeat or a watchdog falls due (for callers that block on the bus)."""
        t = min(b.next_heartbeat for b in self._boards.values())
        wd = self.layout.watchdog_timeout_s
        for v in self.valves:
            if v.state == p.BoardState.OPERATIONAL:
                t = min(t, v.last_cmd_time + wd)
        return t

    def faults(self, node_id: int) -> BoardFaults:
        """The fault-injection switches of board ``node_id`` (mutate them)."""
        return self._boards[node_id].faults

    def state(self, node_id: int) -> p.BoardState:
        return self._boards[node_id].state

    def error(self, node_id: int) -> p.ErrorCode:
        return self._boards[node_id].error

    def setpoint(self, joint: int) -> tuple[float, float]:
        """The pressures the valves of ``joint`` were last told to reach (commanded or safe)."""
        return self.valves[joint].setpoint

    # ------------------------------------------------------------------ behaviour
    def _boot(self, b: _Board, now: float) -> None:
        b.state = p.BoardState.INIT
        b.error = p.ErrorCode.NONE
        b.tx_counters.clear()
        self._heartbeat(b)  # boot-up message
        b.state = p.BoardState.PRE_OPERATIONAL
        b.next_heartbeat = now + self.layout.heartbeat_period_s * b.heartbeat_phase
        if isinstance(b, _ValveBoard):
            b.last_cmd_counter = -1
            b.syncs = 0
            self._apply(b, b.spec.safe_pressure_bar)

    def _on_nmt(self, cmd: int, node: int, now: float) -> None:
        self.counters["nmt"] += 1
        targets = list(self._boards.values()) if node == 0 else [self._boards[node]] if node in self._boards else []
        for b in targets:
            if cmd == p.NmtCommand.START:
                if b.error != p.ErrorCode.NONE:  # CiA 301: the error is gone, say so (EMCY error reset)
                    self._send(b, b.emcy.can_id, b.emcy.encode(p.ErrorCode.NONE, p.BoardState.OPERATIONAL, 0))
                b.state = p.BoardState.OPERATIONAL
                b.error = p.ErrorCode.NONE
                if isinstance(b, _ValveBoard):
                    b.last_cmd_time = now  # the watchdog's grace period starts now
                    b.last_cmd_counter = -1
            elif cmd in (p.NmtCommand.STOP, p.NmtCommand.ENTER_PRE_OPERATIONAL):
                b.state = p.BoardState.STOPPED if cmd == p.NmtCommand.STOP else p.BoardState.PRE_OPERATIONAL
                if isinstance(b, _ValveBoard):
                    self._apply(b, b.spec.safe_pressure_bar)
            elif cmd in (p.NmtCommand.RESET_NODE, p.NmtCommand.RESET_COMMUNICATION):
                self._boot(b, now)

    def _on_sync(self, now: float, counter: int | None) -> None:
        """Every sampling board answers; on a bus with ``send_many`` (udp_hub) the answers leave in one
        system call — on the wire they are still one frame per board, competing by id."""
        many = getattr(self.bus, "send_many", None)
        if many is None:
            self._sample_all(counter)
            return
        self._batch = []
        try:
            self._sample_all(counter)
        finally:
            batch, self._batch = self._batch, None
        if batch:
            try:
                many(batch)
            except (can.CanError, OSError):
                self.counters["tx_error"] += len(batch)

    def _sample_all(self, counter: int | None) -> None:
        self.counters["sync"] += 1
        for bd in self._boards.values():
            bd.own_sync = p.sync_next(bd.own_sync)
            bd.sync_echo = counter if counter is not None else bd.own_sync
        enc = self.encoder
        if enc.sampling:
            q = self.plant.read_encoders()
            self._send(enc, enc.fb.can_id, enc.fb.encode(enc.echo(enc.fb.can_id), 0, q[0], q[1], q[2]))
        for v in self.valves:
            if not v.sampling:
                continue
            v.syncs += 1
            if (v.syncs + v.spec.joint) % v.spec.feedback_divider:
                continue
            pa, pb = self.plant.read_pressures(v.spec.joint)
            status = (p.STATUS_SAFE_PRESSURE if v.state != p.BoardState.OPERATIONAL else 0) | (
                p.STATUS_CMD_ERROR if v.cmd_error else 0)
            v.cmd_error = False
            self._send(v, v.fb.can_id, v.fb.encode(v.echo(v.fb.can_id), status, pa, pb))

    def _on_command(self, v: _ValveBoard, data: bytes | bytearray, now: float) -> None:
        c = self.counters
        if len(data) != p.VALVE_CMD_DLC:
            c["wrong_length"] += 1
            self._reject(v, p.ErrorCode.COMMAND_LENGTH)
            return
        if not crc_ok(v.cmd.seed, data):
            c["crc"] += 1
            if is_protocol1(v.cmd.can_id, data):  # a protocol-1 controller: refuse it, and say why
                if v.error != p.ErrorCode.PROTOCOL_VERSION:
                    c["protocol_version"] += 1
                    self._send(v, v.emcy.can_id, v.emcy.encode(p.ErrorCode.PROTOCOL_VERSION, v.state, 1))
                v.cmd_error = True
                v.error = p.ErrorCode.PROTOCOL_VERSION
                return
            self._reject(v, p.ErrorCode.COMMAND_CRC)
            return
        _, counter, pa, pb = v.cmd.decode(data)
        if v.last_cmd_counter >= 0 and now - v.last_cmd_time <= self.layout.watchdog_timeout_s:
            d = (counter - v.last_cmd_counter) & 0xFF
            if d == 0:
                c["counter_repeat"] += 1
                self._reject(v, p.ErrorCode.COMMAND_COUNTER)
                return
            if d > 1:
                c["counter_jump"] += 1
        v.last_cmd_counter = counter
        if v.state != p.BoardState.OPERATIONAL:
            return  # valid, but only an operational board obeys commands
        c["cmd_ok"] += 1
        v.last_cmd_time = now
        self._apply(v, (pa, pb))

    def _reject(self, v: _ValveBoard, code: p.ErrorCode) -> None:
        v.cmd_error = True
        if v.error == p.ErrorCode.NONE:
            v.error = code  # latched until NMT START / reset

    def _trip(self, v: _ValveBoard, now: float) -> None:
        self.counters["watchdog_trips"] += 1
        v.state = p.BoardState.SAFE
        v.error = p.ErrorCode.COMMAND_TIMEOUT
        self._apply(v, v.spec.safe_pressure_bar)
        since_ms = (now - v.last_cmd_time) * 1000.0 if math.isfinite(v.last_cmd_time) else 65535
        self._send(v, v.emcy.can_id, v.emcy.encode(v.error, v.state, round(since_ms)))

    def _apply(self, v: _ValveBoard, setpoint: tuple[float, float]) -> None:
        v.setpoint = setpoint
        self.plant.set_valve_command(v.spec.joint, setpoint[0], setpoint[1])

    def _heartbeat(self, b: _Board) -> None:
        self._send(b, b.hb.can_id, b.hb.encode(b.state, b.error))

    def _send(self, b: _Board, can_id: int, data: bytearray) -> None:
        if b.faults.silent:
            return
        if b.faults.bad_crc and can_id != b.hb.can_id:  # heartbeats carry no CRC (CiA 301)
            data[b.emcy.crc_pos if can_id == b.emcy.can_id else 0] ^= 0x5A
        fd = self.layout.can_fd and can_id == b.fb_id  # the feedback PDO goes FD on an FD bus
        msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False, is_fd=fd, bitrate_switch=fd)
        if self._batch is not None:
            self._batch.append(msg)
            return
        try:
            self.bus.send(msg)
        except (can.CanError, OSError):
            self.counters["tx_error"] += 1
