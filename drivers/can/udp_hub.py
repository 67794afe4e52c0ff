"""CAN over unicast UDP through a hub on loopback: a shared bus across processes without root or multicast.

A CAN bus is one medium every node hears. ``virtual`` is that medium inside one process; ``udp_multicast``
needs a namespace with a multicast route (docs/design.md#buses-on-one-host); SocketCAN needs ``vcan``.
:class:`CanHub` is the
medium as one UDP socket on ``127.0.0.1``: every datagram a node sends reaches every *other* registered node,
so a node never hears itself (as on CAN with own-message receive off). Ideal mode forwards in arrival order
at once; medium mode (``bitrate``, what ``softarm sim canhub`` runs by default) puts every frame through
:class:`~drivers.can.medium.BusMedium`: serialised at the bit rate, arbitration by id, refusals and drops
counted. Kernel receive-buffer drops are counted too (``SO_RXQ_OVFL``), at the hub and at every node.

:class:`UdpHubBus` is the python-can node. Its socket is *connected* to the hub, so the kernel drops
datagrams from anyone else and reports a hub that is not there as ``ConnectionRefusedError`` (raised as
``can.CanOperationError``). It registers with a HELLO and repeats it while idle; the hub forgets a node
that has been silent for :data:`NODE_TIMEOUT_S` or that said BYE. Timestamps are the receiver's clock
at ``recv`` (as SocketCAN's kernel receive stamp would be), so nothing depends on clocks agreeing.

Datagram (little-endian, :data:`HEADER`): version u8, kind u8 (frame / hello / bye / frames), flags u8
(extended, remote, error, fd, brs, esi), length u8, arbitration id u32, then ``length`` data bytes.
A *frames* datagram (kind 3, flags 0, id 0) carries ``length`` (1..:data:`MAX_BATCH`) complete frame
datagrams back to back: what a node sends in one go (the three valve setpoints of a cycle) costs one
system call and one wake-up of the hub instead of one per frame; the hub puts each frame on the medium
on its own, and forwards frames that leave together as one frames datagram. A malformed frames datagram
is dropped whole. Anything else is dropped and counted, never raised.
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import select
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import can

from .medium import BusMedium

log = logging.getLogger(__name__)
EARLY_S = 150e-6  # medium mode: a frame may leave up to this before its modelled end (about one 8-byte frame)
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # Linux: the kernel's count of datagrams dropped on this socket
_OVFL = struct.Struct("I")

VERSION = 1
HEADER = struct.Struct("<BBBBI")
KIND_FRAME, KIND_HELLO, KIND_BYE, KIND_FRAMES = 0, 1, 2, 3
F_EXTENDED, F_REMOTE, F_ERROR, F_FD, F_BRS, F_ESI = 1, 2, 4, 8, 16, 32
MAX_DATA = 64
MAX_BATCH = 16  # frames in one frames datagram
MAX_DATAGRAM = HEADER.size + MAX_BATCH * (HEADER.size + MAX_DATA)
HELLO_PERIOD_S = 0.5
NODE_TIMEOUT_S = 5.0
DEFAULT_HUB = "127.0.0.1:47400"


def parse_endpoint(channel: str, *, any_port: bool = False) -> tuple[str, int]:
    """``"HOST:PORT"`` with a numeric IPv4 host (the hub is a loopback service) -> ``(host, port)``;
    ``any_port`` also accepts port 0 (let the kernel choose, for a hub)."""
    host, sep, port_s = channel.rpartition(":")
    if not sep:
        raise ValueError(f"udp_hub channel {channel!r}: must be HOST:PORT, e.g. {DEFAULT_HUB}")
    try:
        ipaddress.IPv4Address(host)
        port = int(port_s)
    except ValueError:
        raise ValueError(f"udp_hub channel {channel!r}: HOST must be an IPv4 address and PORT a number, "
                         f"e.g. {DEFAULT_HUB}") from None
    if not (0 if any_port else 1) <= port <= 65535:
        raise ValueError(f"udp_hub channel {channel!r}: port {port} is outside 1..65535")
    return host, port


def encode_frame(msg: can.Message) -> bytes:
    data = bytes(msg.data)
    if len(data) > MAX_DATA:
        raise ValueError(f"CAN frame with {len(data)} data bytes: at most {MAX_DATA}")
    flags = ((F_EXTENDED if msg.is_extended_id else 0) | (F_REMOTE if msg.is_remote_frame else 0)
             | (F_ERROR if msg.is_error_frame else 0) | (F_FD if msg.is_fd else 0)
             | (F_BRS if msg.bitrate_switch else 0) | (F_ESI if msg.error_state_indicator else 0))
    length = msg.dlc if msg.is_remote_frame else len(data)
    return HEADER.pack(VERSION, KIND_FRAME, flags, length, msg.arbitration_id) + data


def _control(kind: int) -> bytes:
    return HEADER.pack(VERSION, kind, 0, 0, 0)


HELLO, BYE = _control(KIND_HELLO), _control(KIND_BYE)


def datagram_kind(buf: bytes) -> int | None:
    """The kind of a well-formed datagram, ``None`` for anything the hub or a node must drop."""
    if len(buf) < HEADER.size:
        return None
    version, kind, flags, length, can_id = HEADER.unpack_from(buf)
    if version != VERSION or kind not in (KIND_FRAME, KIND_HELLO, KIND_BYE, KIND_FRAMES):
        return None
    if kind == KIND_FRAMES:
        return kind if split_frames(buf) is not None else None
    if kind != KIND_FRAME:
        return kind if len(buf) == HEADER.size else None
    return kind if _frame_len(buf, 0) == len(buf) else None


def _frame_len(buf: bytes, off: int) -> int:
    """Length of the well-formed frame record at ``off`` (header + data), or -1."""
    if len(buf) - off < HEADER.size:
        return -1
    version, kind, flags, length, can_id = HEADER.unpack_from(buf, off)
    if version != VERSION or kind != KIND_FRAME or flags & ~0x3F or length > MAX_DATA:
        return -1
    if can_id > (0x1FFFFFFF if flags & F_EXTENDED else 0x7FF):
        return -1
    n = HEADER.size + (0 if flags & F_REMOTE else length)
    return n if off + n <= len(buf) else -1


def split_frames(buf: bytes) -> list[bytes] | None:
    """The frame datagrams inside a frames datagram, or None when any part of it is malformed."""
    if len(buf) < HEADER.size or len(buf) > MAX_DATAGRAM:
        return None
    version, kind, flags, count, can_id = HEADER.unpack_from(buf)
    if version != VERSION or kind != KIND_FRAMES or flags or can_id or not 1 <= count <= MAX_BATCH:
        return None
    out, off = [], HEADER.size
    for _ in range(count):
        n = _frame_len(buf, off)
        if n < 0:
            return None
        out.append(buf[off:off + n])
        off += n
    return out if off == len(buf) else None


def join_frames(frames: Sequence[bytes]) -> bytes:
    """One frames datagram of up to :data:`MAX_BATCH` frame datagrams (a single frame is sent as itself)."""
    if not 1 <= len(frames) <= MAX_BATCH:
        raise ValueError(f"a frames datagram carries 1..{MAX_BATCH} frames, not {len(frames)}")
    if len(frames) == 1:
        return frames[0]
    return HEADER.pack(VERSION, KIND_FRAMES, 0, len(frames), 0) + b"".join(frames)


def decode_frame(buf: bytes, timestamp: float, channel: str) -> can.Message | None:
    """The frame in a datagram, or ``None`` when it is malformed or not a frame."""
    if datagram_kind(buf) != KIND_FRAME:
        return None
    _v, _k, flags, length, can_id = HEADER.unpack_from(buf)
    remote = bool(flags & F_REMOTE)
    return can.Message(timestamp=timestamp, arbitration_id=can_id, is_extended_id=bool(flags & F_EXTENDED),
                       is_remote_frame=remote, is_error_frame=bool(flags & F_ERROR), is_fd=bool(flags & F_FD),
                       bitrate_switch=bool(flags & F_BRS), error_state_indicator=bool(flags & F_ESI),
                       dlc=length, data=None if remote else buf[HEADER.size:], channel=channel,
                       check=False)


class UdpHubBus(can.BusABC):
    """A python-can node on a :class:`CanHub` (``open_bus("udp_hub", "127.0.0.1:PORT", ...)``)."""

    def __init__(self, channel: str = DEFAULT_HUB, **kwargs: Any) -> None:
        self._hub = parse_endpoint(channel)
        self.channel_name = f"{self._hub[0]}:{self._hub[1]}"  # every received frame carries it
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((self._hub[0], 0))
            self._sock.connect(self._hub)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)
        _enable_overflow_count(self._sock)
        self._last_tx = 0.0
        self._rx_pending: deque[bytes] = deque()  # the rest of a frames datagram
        self.bad_datagrams = 0
        self.rx_dropped = 0  # datagrams the kernel dropped because this node did not read fast enough
        self.channel_info = f"udp_hub {channel} (node {self._sock.getsockname()[1]})"
        super().__init__(channel=channel, **kwargs)
        self._hello()

    def _hello(self) -> None:
        self._tx(HELLO)

    def _tx(self, buf: bytes) -> None:
        try:
            self._sock.send(buf)
        except ConnectionRefusedError as e:
            raise can.CanOperationError(f"{self.channel_info}: no hub is listening") from e
        except BlockingIOError as e:
            raise can.CanOperationError(f"{self.channel_info}: send buffer full") from e
        except OSError as e:
            raise can.CanOperationError(f"{self.channel_info}: {e}") from e
        self._last_tx = time.monotonic()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        try:
            buf = encode_frame(msg)
        except ValueError as e:
            raise can.CanOperationError(str(e)) from e
        self._tx(buf)

    def send_many(self, msgs: Iterable[can.Message]) -> None:
        """Several frames in one datagram (one system call), in order; on the wire they are separate frames
        that compete by id as any others. More than :data:`MAX_BATCH` go out in several datagrams."""
        try:
            bufs = [encode_frame(m) for m in msgs]
        except ValueError as e:
            raise can.CanOperationError(str(e)) from e
        for i in range(0, len(bufs), MAX_BATCH):
            self._tx(join_frames(bufs[i:i + MAX_BATCH]))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        pending = self._rx_pending
        while True:
            if pending:
                buf = pending.popleft()
            else:
                try:
                    buf, anc, _flags, _addr = self._sock.recvmsg(MAX_DATAGRAM + 1, _ANC_SIZE)
                    self.rx_dropped = _overflow(anc, self.rx_dropped)
                except BlockingIOError:
                    buf = b""
                except ConnectionRefusedError:  # the hub went away; keep calling HELLO until it is back
                    buf = b""
                if len(buf) > HEADER.size and buf[1] == KIND_FRAMES:
                    parts = split_frames(buf)
                    if parts is None:
                        self.bad_datagrams += 1
                        continue
                    buf = parts[0]
                    pending.extend(parts[1:])
            if buf:
                msg = decode_frame(buf, time.time(), self.channel_name)
                if msg is not None:
                    return msg, False
                self.bad_datagrams += 1
                continue
            now = time.monotonic()
            if now - self._last_tx >= HELLO_PERIOD_S:
                with contextlib.suppress(can.CanOperationError):
                    self._hello()
            if deadline is not None and now >= deadline:
                return None, False
            wait = HELLO_PERIOD_S if deadline is None else min(HELLO_PERIOD_S, deadline - now)
            select.select([self._sock], [], [], max(0.0, wait))

    @property
    def local_address(self) -> tuple[str, int]:
        """This node's own UDP address (what the hub sends to)."""
        host, port = self._sock.getsockname()
        return str(host), int(port)

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        if self._sock.fileno() >= 0:
            with contextlib.suppress(OSError):
                self._sock.send(BYE)
            self._sock.close()
        super().shutdown()


_ANC_SIZE = socket.CMSG_SPACE(_OVFL.size)


def _enable_overflow_count(sock: socket.socket) -> None:
    with contextlib.suppress(OSError):
        sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)


def _overflow(anc: list[tuple[int, int, bytes]], previous: int) -> int:
    """The kernel's cumulative drop count from a datagram's ancillary data (unchanged without one)."""
    for level, kind, data in anc:
        if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(data) >= _OVFL.size:
            return int(_OVFL.unpack_from(data)[0])
    return previous


@dataclass
class HubCounters:
    datagrams: int = 0
    frames_forwarded: int = 0  # datagrams sent to nodes (a frame counts once per receiving node)
    bad_datagrams: int = 0
    send_errors: int = 0
    nodes_joined: int = 0
    nodes_left: int = 0
    nodes_timed_out: int = 0
    refused_too_long: int = 0  # classic frames with more than 8 data bytes (ideal mode too)
    dropped_kernel: int = 0  # datagrams the kernel dropped before the hub read them (SO_RXQ_OVFL)


class CanHub:
    """The shared medium: forwards every frame to every other node.

    ``CanHub("127.0.0.1:0")`` picks a free port (see :attr:`channel`). :meth:`serve` blocks until
    :meth:`stop`; :meth:`start` runs it on a daemon thread. One thread, one socket.

    With ``bitrate`` the hub behaves like the bus (:class:`~drivers.can.medium.BusMedium`): frames go out
    one at a time at the bit rate with worst-case stuffing, competing frames in arbitration order, frames
    classic CAN cannot carry refused (FD only with ``fd_data_bitrate``), optional bit errors with
    retransmission; every refusal and drop counted in :meth:`stats` and logged once per reason. Without
    it (ideal mode) frames are forwarded at once in arrival order.
    """

    def __init__(self, listen: str = DEFAULT_HUB, *, bitrate: int | None = None,
                 fd_data_bitrate: int | None = None, bit_error_rate: float = 0.0, seed: int | None = None,
                 capture: int = 0) -> None:
        host, port = parse_endpoint(listen, any_port=True)
        self.medium: BusMedium[tuple[bytes, tuple[str, int]]] | None = None
        if bitrate is not None:
            self.medium = BusMedium(bitrate, fd_data_bitrate=fd_data_bitrate, bit_error_rate=bit_error_rate,
                                    seed=seed)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        except OSError:
            self._sock.close()
            raise
        _enable_overflow_count(self._sock)
        self.address: tuple[str, int] = self._sock.getsockname()
        self.channel = f"{self.address[0]}:{self.address[1]}"
        self.counters = HubCounters()
        self._nodes: dict[tuple[str, int], float] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._warned: set[str] = set()
        # with ``capture`` > 0: (time on the wire, datagram) of the first ``capture`` frames, in bus order —
        # the end of the frame's last bit in medium mode, the forwarding time in ideal mode (CLOCK_MONOTONIC)
        self.capture_limit = capture
        self.captured: list[tuple[float, bytes]] = []
        self.capture_dropped = 0

    def stats(self) -> dict[str, int | float]:
        """The counters (and the medium's, in medium mode) and how many nodes are registered now."""
        out: dict[str, int | float] = {**asdict(self.counters), "nodes_now": len(self._nodes)}
        if self.medium is not None:
            out.update({f"medium_{k}": v for k, v in self.medium.stats().items()})
        return out

    def captured_messages(self) -> list[can.Message]:
        """The captured frames as python-can messages stamped with their time on the wire."""
        out = []
        for t, buf in self.captured:
            m = decode_frame(buf, t, self.channel)
            if m is not None:
                out.append(m)
        return out

    def _dropped(self, why: str) -> None:
        if why not in self._warned:
            self._warned.add(why)
            log.warning("canhub %s: a frame %s (counted in stats; logged once)", self.channel, why.replace("_", " "))

    def start(self) -> CanHub:
        self._thread = threading.Thread(target=self.serve, name=f"softarm-canhub-{self.address[1]}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> CanHub:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def serve(self) -> None:
        sock, nodes, c, medium = self._sock, self._nodes, self.counters, self.medium
        last_sweep = time.monotonic()
        bufsize = MAX_DATAGRAM + 1
        while not self._stop.is_set():
            timeout = 0.2
            if medium is not None:
                ev = medium.next_event()
                if ev is not None:
                    timeout = max(0.0, min(timeout, ev - EARLY_S - time.monotonic()))
            ready, _, _ = select.select([sock], [], [], timeout)
            now = time.monotonic()
            if now - last_sweep >= 1.0:
                last_sweep = now
                for addr in [a for a, t in nodes.items() if now - t > NODE_TIMEOUT_S]:
                    del nodes[addr]
                    c.nodes_timed_out += 1
                    log.info("canhub %s: node %s silent for %.0f s, forgotten", self.channel, addr, NODE_TIMEOUT_S)
            for _ in range(256 if ready else 0):  # drain what is queued, then look at the wire and the stop flag
                try:
                    buf, anc, _fl, addr = sock.recvmsg(bufsize, _ANC_SIZE, socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # ICMP errors from a node that went away surface here on Linux
                    c.send_errors += 1
                    continue
                c.dropped_kernel = _overflow(anc, c.dropped_kernel)
                c.datagrams += 1
                kind = datagram_kind(buf)
                if kind is None:
                    c.bad_datagrams += 1
                    continue
                if kind == KIND_BYE:
                    if nodes.pop(addr, None) is not None:
                        c.nodes_left += 1
                    continue
                if addr not in nodes:
                    c.nodes_joined += 1
                    log.info("canhub %s: node %s joined", self.channel, addr)
                nodes[addr] = now
                if kind == KIND_FRAME:
                    self._take(buf, addr, now)
                elif kind == KIND_FRAMES:
                    parts = split_frames(buf) or []
                    if medium is None and all(self._classic_ok(f) for f in parts):
                        self._forward(buf, addr, now, parts)  # ideal mode: the batch goes on as it came
                    else:
                        for f in parts:
                            self._take(f, addr, now)
            if medium is not None:
                # a frame whose end is under EARLY_S away leaves now: an idle bus costs no extra wake-up (under
                # load that wake-up can take milliseconds); the model's clock keeps rate and order exact.
                # Frames leaving together from one sender go on as one frames datagram.
                due = medium.due(time.monotonic(), EARLY_S)
                i = 0
                while i < len(due):
                    t_wire, (buf, addr) = due[i]
                    group = [buf]
                    while (i + len(group) < len(due) and due[i + len(group)][1][1] == addr
                           and len(group) < MAX_BATCH):
                        group.append(due[i + len(group)][1][0])
                    if len(group) == 1:
                        self._forward(buf, addr, t_wire)
                    else:
                        self._forward(join_frames(group), addr, t_wire, group,
                                      [due[i + k][0] for k in range(len(group))])
                    i += len(group)

    @staticmethod
    def _classic_ok(buf: bytes) -> bool:
        _v, _k, flags, length, _id = HEADER.unpack_from(buf)
        return bool(flags & (F_FD | F_REMOTE)) or length <= 8

    def _take(self, buf: bytes, addr: tuple[str, int], now: float) -> None:
        """One frame from ``addr``: refused (too long for classic CAN), forwarded at once (ideal mode, error
        reports) or put on the medium."""
        c, medium = self.counters, self.medium
        _v, _k, flags, length, can_id = HEADER.unpack_from(buf)
        n_data = 0 if flags & F_REMOTE else length
        if not flags & F_FD and n_data > 8:
            c.refused_too_long += 1
            self._dropped("refused_too_long")
            return
        if medium is None or flags & F_ERROR:  # ideal mode; a node's own error report is no frame
            self._forward(buf, addr, now)
            return
        why = medium.submit(can_id, n_data, (buf, addr), now, fd=bool(flags & F_FD),
                            extended=bool(flags & F_EXTENDED))
        if why is not None:
            self._dropped(why)

    def _forward(self, buf: bytes, src: tuple[str, int], t_wire: float, frames: Sequence[bytes] = (),
                 t_frames: Sequence[float] = ()) -> None:
        """Send ``buf`` (a frame, or a frames datagram of ``frames`` leaving at ``t_frames``, default all at
        ``t_wire``) to every other node; the capture and the counters count frames, not datagrams."""
        parts = frames or (buf,)
        if self.capture_limit:
            for k, f in enumerate(parts):
                if len(self.captured) < self.capture_limit:
                    self.captured.append((t_frames[k] if t_frames else t_wire, f))
                else:
                    self.capture_dropped += 1
        c = self.counters
        for other in self._nodes:
            if other != src:
                try:
                    self._sock.sendto(buf, other)
                    c.frames_forwarded += len(parts)
                except OSError:
                    c.send_errors += 1
