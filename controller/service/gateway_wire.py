"""What crosses between the command gateway process and the loop's process: fixed-size records, bounded blobs.

The gateway process (controller/service/gateway_child.py) parses and validates every command and status query;
the loop's process (controller/service/gateway.py) receives only what this module defines, so nothing a peer
sends is ever parsed there:

- over a pipe (``multiprocessing`` connection, ``send_bytes``/``recv_bytes``: length-framed bytes, never
  pickled), fixed-size records: a validated command (:func:`encode_command`, the gateway to the loop's
  process), a status request and the loop's verdict on a ``get`` or "status ready" (the other way);
- in one shared-memory block (:class:`GatewayShm`), three seqlocked blobs, each with one writer: the status
  record (the loop's process writes its status JSON there, bounded by :data:`STATUS_BYTES`), the gateway's
  counters (the gateway writes them, JSON, :data:`STATS_BYTES`) and the supervisor state (the loop's process,
  for the ``state`` of a refusal's reply).

The loop's process re-checks every record it decodes (op, joint count, finite targets inside the limits,
policy, pct): a record that does not decode is counted and dropped, never applied.
"""

from __future__ import annotations

import contextlib
import json
import math
import struct
import time
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from controller.perception.shm import _attach, _buf, _Seqlock
from controller.service.commands import FIELDS, MAX_ID_CHARS, MAX_ID_INT, Command

OPS: tuple[str, ...] = tuple(FIELDS)
MAX_JOINTS = 8
ID_BYTES = 4 * MAX_ID_CHARS  # UTF-8 of an id of MAX_ID_CHARS characters
STATE_BYTES = 32
REASON_BYTES = 240
NO_POLICY = 255

# kind b"C": token (0: a put, no verdict wanted), op, id kind (0 none, 1 int, 2 str), joints, id int, q, policy,
# pct (NaN: none), id length, id bytes
_CMD = struct.Struct(f"<cIBBBq{MAX_JOINTS}dBdH{ID_BYTES}s")
_SEQ = struct.Struct("<cI")  # b"S" status request n (gateway -> loop's process); b"s" status n ready (back)
_VERDICT = struct.Struct(f"<cIBH{STATE_BYTES}sH{REASON_BYTES}s")  # b"V": token, ok, state, reason
#: the longest message either side sends; a longer one means the peer process is broken (it is restarted)
MAX_MESSAGE = max(_CMD.size, _SEQ.size, _VERDICT.size)

STATUS_BYTES = 256 * 1024
STATS_BYTES = 16 * 1024
STATE_BLOB_BYTES = 64


class RecordError(ValueError):
    """A record the loop's process will not apply (it never comes from a healthy gateway)."""


def _cut(text: str, limit: int) -> bytes:
    b = text.encode("utf-8", "replace")
    if len(b) <= limit:
        return b
    return b[:limit].decode("utf-8", "ignore").encode()


def encode_command(cmd: Command, token: int, policies: tuple[str, ...]) -> bytes:
    """A validated command as one fixed-size record (:data:`_CMD`)."""
    q = np.zeros(MAX_JOINTS)
    nq = 0
    if cmd.op == "move":
        qa = np.asarray(cmd.args["q"], dtype=float)
        nq = len(qa)
        q[:nq] = qa
    policy = NO_POLICY
    pct = math.nan
    if cmd.op == "stiffness":
        policy = policies.index(cmd.args["policy"])
        pct = float(cmd.args.get("pct", math.nan))
    id_kind, id_int, id_b = 0, 0, b""
    if isinstance(cmd.id, bool) or cmd.id is None:
        pass
    elif isinstance(cmd.id, int):
        id_kind, id_int = 1, cmd.id
    else:
        id_kind, id_b = 2, _cut(str(cmd.id), ID_BYTES)
    return _CMD.pack(b"C", token, OPS.index(cmd.op), id_kind, nq, id_int, *q, policy, pct, len(id_b), id_b)


def decode_command(buf: bytes, policies: tuple[str, ...], limits: np.ndarray) -> tuple[int, Command]:
    """(token, command) from a :data:`_CMD` record, re-checked against ``limits``; raises RecordError."""
    if len(buf) != _CMD.size or buf[:1] != b"C":
        raise RecordError(f"command record of {len(buf)} bytes")
    f = _CMD.unpack(buf)
    token, op_i, id_kind, nq, id_int = f[1:6]
    q = f[6:6 + MAX_JOINTS]
    policy_i, pct, id_len, id_b = f[6 + MAX_JOINTS:]
    if op_i >= len(OPS):
        raise RecordError(f"op code {op_i}")
    op = OPS[op_i]
    cid: str | int | None = None
    if id_kind == 1:
        if abs(id_int) > MAX_ID_INT:
            raise RecordError("id out of range")
        cid = id_int
    elif id_kind == 2:
        if id_len > ID_BYTES:
            raise RecordError("id length")
        try:
            cid = id_b[:id_len].decode("utf-8")
        except UnicodeDecodeError:
            raise RecordError("id encoding") from None
    elif id_kind != 0:
        raise RecordError(f"id kind {id_kind}")
    args: dict[str, Any] = {}
    if op == "move":
        if nq != len(limits):
            raise RecordError(f"{nq} joint targets for {len(limits)} joints")
        qa = np.array(q[:nq], dtype=float)
        if not np.all(np.isfinite(qa)) or np.any(np.abs(qa) > limits):
            raise RecordError("joint target not finite or outside the limits")
        args["q"] = qa
    elif op == "stiffness":
        if policy_i >= len(policies):
            raise RecordError(f"policy code {policy_i}")
        args["policy"] = policies[policy_i]
        if pct == pct:
            if not 1.0 <= pct <= 100.0:
                raise RecordError("pct outside [1, 100]")
            args["pct"] = float(pct)
        elif args["policy"] == "constant":
            raise RecordError("constant without pct")
    return token, Command(op, args, cid)


def encode_seq(kind: bytes, n: int) -> bytes:
    return _SEQ.pack(kind, n & 0xFFFFFFFF)


def decode_seq(buf: bytes) -> int:
    if len(buf) != _SEQ.size:
        raise RecordError(f"sequence record of {len(buf)} bytes")
    return int(_SEQ.unpack(buf)[1])


def encode_verdict(token: int, ok: bool, state: str, reason: str) -> bytes:
    s, r = _cut(state, STATE_BYTES), _cut(reason, REASON_BYTES)
    return _VERDICT.pack(b"V", token, int(ok), len(s), s, len(r), r)


def decode_verdict(buf: bytes) -> tuple[int, bool, str, str]:
    if len(buf) != _VERDICT.size or buf[:1] != b"V":
        raise RecordError(f"verdict record of {len(buf)} bytes")
    _, token, ok, ns, s, nr, r = _VERDICT.unpack(buf)
    return token, bool(ok), s[:ns].decode("utf-8", "replace"), r[:nr].decode("utf-8", "replace")


class _Blob:
    """One seqlocked blob in a shared block: seq (int64), tag (int64), length (int64), then the bytes."""

    HEADER = 24

    def __init__(self, buf: memoryview, offset: int, capacity: int) -> None:
        self.capacity = capacity
        self._lock = _Seqlock(buf[offset:offset + 8])
        self._hdr = np.ndarray((3,), dtype=np.int64, buffer=buf, offset=offset)
        self._data = np.ndarray((capacity,), dtype=np.uint8, buffer=buf, offset=offset + self.HEADER)

    @classmethod
    def nbytes(cls, capacity: int) -> int:
        return cls.HEADER + ((capacity + 7) // 8) * 8

    def write(self, blob: bytes, tag: int = 0) -> None:
        """Raises ValueError (nothing written) when ``blob`` is longer than the capacity."""
        if len(blob) > self.capacity:
            raise ValueError(f"blob of {len(blob)} bytes > {self.capacity}")
        self._lock.begin_write()
        self._data[:len(blob)] = np.frombuffer(blob, dtype=np.uint8)
        self._hdr[1] = tag
        self._hdr[2] = len(blob)
        self._lock.end_write()

    def read(self) -> tuple[int, bytes]:
        """(tag, bytes) — (0, b"") when never written or when the writer never let go."""
        for _ in range(1000):
            s0 = self._lock.value()
            if s0 & 1:
                time.sleep(0)
                continue
            tag, n = int(self._hdr[1]), int(self._hdr[2])
            n = min(max(n, 0), self.capacity)
            data = self._data[:n].tobytes()
            if self._lock.value() == s0:
                return tag, data
        return 0, b""

    def release(self) -> None:
        del self._lock, self._hdr, self._data


class GatewayShm:
    """The status, gateway-stats and state blobs; created by the loop's process, attached by the gateway."""

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool) -> None:
        self.shm, self._owner = shm, owner
        buf = _buf(shm)
        off = 0
        self.status = _Blob(buf, off, STATUS_BYTES)
        off += _Blob.nbytes(STATUS_BYTES)
        self.stats = _Blob(buf, off, STATS_BYTES)
        off += _Blob.nbytes(STATS_BYTES)
        self.state = _Blob(buf, off, STATE_BLOB_BYTES)
        self.closed = False

    @staticmethod
    def nbytes() -> int:
        return sum(_Blob.nbytes(c) for c in (STATUS_BYTES, STATS_BYTES, STATE_BLOB_BYTES))

    @classmethod
    def create(cls) -> GatewayShm:
        shm = shared_memory.SharedMemory(create=True, size=cls.nbytes())
        _buf(shm)[:] = b"\0" * cls.nbytes()
        return cls(shm, owner=True)

    @classmethod
    def attach(cls, name: str) -> GatewayShm:
        return cls(_attach(name), owner=False)

    @property
    def name(self) -> str:
        return self.shm.name

    def read_stats(self) -> dict[str, Any]:
        """The gateway's counters ({} before its first write)."""
        try:  # closing (another thread, at shutdown) releases the views under a reader: then nothing
            if self.closed:
                return {}
            _, blob = self.stats.read()
            out = json.loads(blob) if blob else {}
        except (AttributeError, TypeError, ValueError):
            return {}
        return out if isinstance(out, dict) else {}

    def read_state(self) -> str:
        try:
            if self.closed:
                return ""
            _, blob = self.state.read()
        except (AttributeError, TypeError, ValueError):
            return ""
        return blob.decode("utf-8", "replace")

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for b in (self.status, self.stats, self.state):
            b.release()
        with contextlib.suppress(Exception):
            self.shm.close()
        if self._owner:
            with contextlib.suppress(FileNotFoundError):
                self.shm.unlink()
