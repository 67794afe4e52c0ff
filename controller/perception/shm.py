"""Shared memory between the loop process and the perception process: no pickling of arrays, no lock.

Two one-writer structures, each a seqlock (the writer makes the sequence odd, writes, makes it even; a
reader copies and retries when the sequence moved or was odd), so neither side can ever block the other:

- :class:`QHistory` — the loop's (t, q) ring, written once per cycle by the loop, read by perception to
  self-filter a frame at the q of its capture time (what ``ControllerService.joint_state_at`` does in one
  process).
- :class:`SnapshotChannel` — a double buffer of C-obstacle snapshots, written by perception once per frame,
  read by the loop process's receiver thread. The grids (occupied, occluded) are raw planes; the snapshot's
  other fields (stamp, seq, distances, stats and whatever perception adds) travel as a small bounded
  metadata blob beside them.

Both are created by the loop process (:meth:`create`) and attached by name in the child (:meth:`attach`);
the creator unlinks them on :meth:`close`.
"""

from __future__ import annotations

import contextlib
import math
import pickle
import time
from dataclasses import dataclass, fields
from multiprocessing import shared_memory
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.perception.cobstacle import CObstacleSnapshot

FloatArray = NDArray[np.float64]
_SEQ = 0  # int64 slot of the sequence counter in every header


def _attach(name: str) -> shared_memory.SharedMemory:
    """Attach by name without registering with the resource tracker: only the creator owns (and unlinks) the
    block, and its tracker unlinks it if the creator dies. (Python < 3.13 registers every attach, and the
    attacher's exit or unregister would then unlink or forget the creator's block.)"""
    from multiprocessing import resource_tracker

    register = resource_tracker.register

    def skip_shm(rname: str, rtype: str) -> None:
        if rtype != "shared_memory":
            register(rname, rtype)

    resource_tracker.register = skip_shm  # type: ignore[assignment]
    try:
        return shared_memory.SharedMemory(name=name, create=False)
    finally:
        resource_tracker.register = register


def _buf(shm: shared_memory.SharedMemory) -> memoryview:
    buf = shm.buf
    if buf is None:
        raise ValueError(f"shared memory {shm.name} is closed")
    return buf


class _Seqlock:
    """The sequence counter at the head of a block (int64, aligned): odd while the writer is inside."""

    def __init__(self, buf: memoryview) -> None:
        self._seq = np.ndarray((1,), dtype=np.int64, buffer=buf, offset=0)

    def begin_write(self) -> None:
        self._seq[0] += 1

    def end_write(self) -> None:
        self._seq[0] += 1

    def value(self) -> int:
        return int(self._seq[0])


class QHistory:
    """Ring of the loop's newest ``size`` (t, q): one writer (the loop), any number of readers."""

    HEADER = 16  # seq, count (int64 each)

    def __init__(self, buf: memoryview, size: int, n: int, shm: shared_memory.SharedMemory | None = None,
                 owner: bool = False) -> None:
        self.shm, self.size, self.n, self._owner = shm, size, n, owner
        self._lock = _Seqlock(buf)
        self._count = np.ndarray((1,), dtype=np.int64, buffer=buf, offset=8)
        self.t = np.ndarray((size,), dtype=np.float64, buffer=buf, offset=self.HEADER)
        self.q = np.ndarray((size, n), dtype=np.float64, buffer=buf, offset=self.HEADER + 8 * size)

    @classmethod
    def nbytes(cls, size: int, n: int) -> int:
        return cls.HEADER + 8 * size * (n + 1)

    @classmethod
    def local(cls, size: int, n: int) -> QHistory:
        """In this process only (lock-step, threads): the same ring over ordinary memory."""
        h = cls(memoryview(bytearray(cls.nbytes(size, n))), size, n)
        h.t[:] = -math.inf
        return h

    @classmethod
    def create(cls, size: int, n: int) -> QHistory:
        shm = shared_memory.SharedMemory(create=True, size=cls.nbytes(size, n))
        h = cls(_buf(shm), size, n, shm, owner=True)
        h.t[:] = -math.inf
        h._count[0] = 0
        return h

    @classmethod
    def attach(cls, name: str, size: int, n: int) -> QHistory:
        shm = _attach(name)
        return cls(_buf(shm), size, n, shm)

    @property
    def name(self) -> str:
        if self.shm is None:
            raise ValueError("a local QHistory has no shared-memory name")
        return self.shm.name

    def write(self, t: float, q: FloatArray) -> None:
        """One cycle's (t, q): a handful of stores, never a system call."""
        i = int(self._count[0]) % self.size
        self._lock.begin_write()
        self.t[i] = t
        self.q[i] = q
        self._count[0] += 1
        self._lock.end_write()

    def at(self, t: float) -> FloatArray | None:
        """q of the newest entry at or before ``t`` (the oldest when ``t`` is older); None with no history."""
        for _ in range(100):
            s0 = self._lock.value()
            if s0 & 1:
                time.sleep(0)
                continue
            ts = self.t.copy()
            qs = self.q.copy()
            if self._lock.value() != s0:
                continue
            valid = np.isfinite(ts)
            if not valid.any():
                return None
            before = valid & (ts <= t)
            j = int(np.argmax(np.where(before, ts, -math.inf))) if before.any() else \
                int(np.argmin(np.where(valid, ts, math.inf)))
            return qs[j]
        return None  # the writer never let go (it cannot stall inside: a few stores) — treat as no history

    def close(self) -> None:
        if self.shm is None:
            return
        del self.t, self.q, self._count, self._lock  # the views must go before the block can be closed
        with contextlib.suppress(Exception):
            self.shm.close()
        if self._owner:
            with contextlib.suppress(FileNotFoundError):
                self.shm.unlink()


@dataclass(frozen=True)
class ChannelLayout:
    """Sizes of a :class:`SnapshotChannel`: the grid shape and the metadata blob's bound."""

    shape: tuple[int, ...]
    meta_bytes: int = 64 * 1024

    @property
    def cells(self) -> int:
        return int(np.prod(self.shape))

    @property
    def slot_bytes(self) -> int:
        return 8 + 2 * self.cells + self.meta_bytes  # meta length, occupied, occluded, meta

    def nbytes(self) -> int:
        return SnapshotChannel.HEADER + 2 * self.slot_bytes


_GRIDS = ("occupied", "occluded")


class MetadataTooLarge(ValueError):
    pass


class SnapshotChannel:
    """Double buffer of snapshots: the writer fills the slot not published, then flips ``current``.

    Header: seq (int64), current slot (int64), published count (int64), status blob length (int64), then a
    bounded status blob (perception's stats and liveness, written about twice a second even with no frames).
    """

    HEADER = 32 + 16 * 1024
    STATUS_BYTES = 16 * 1024

    def __init__(self, shm: shared_memory.SharedMemory, layout: ChannelLayout, owner: bool) -> None:
        self.shm, self.layout, self._owner = shm, layout, owner
        buf = _buf(shm)
        self._lock = _Seqlock(buf)
        self._hdr = np.ndarray((4,), dtype=np.int64, buffer=buf, offset=0)
        self._status = np.ndarray((self.STATUS_BYTES,), dtype=np.uint8, buffer=buf, offset=32)
        self._slots = []
        for k in range(2):
            off = self.HEADER + k * layout.slot_bytes
            mlen = np.ndarray((1,), dtype=np.int64, buffer=buf, offset=off)
            occ = np.ndarray(layout.shape, dtype=np.bool_, buffer=buf, offset=off + 8)
            occl = np.ndarray(layout.shape, dtype=np.bool_, buffer=buf, offset=off + 8 + layout.cells)
            meta = np.ndarray((layout.meta_bytes,), dtype=np.uint8, buffer=buf, offset=off + 8 + 2 * layout.cells)
            self._slots.append((mlen, occ, occl, meta))

    @classmethod
    def create(cls, layout: ChannelLayout) -> SnapshotChannel:
        ch = cls(shared_memory.SharedMemory(create=True, size=layout.nbytes()), layout, owner=True)
        ch._hdr[:] = 0
        return ch

    @classmethod
    def attach(cls, name: str, layout: ChannelLayout) -> SnapshotChannel:
        return cls(_attach(name), layout, owner=False)

    @property
    def name(self) -> str:
        return self.shm.name

    @property
    def published(self) -> int:
        return int(self._hdr[2])

    # ------------------------------------------------------------------ writer (perception process)

    def write(self, snap: CObstacleSnapshot) -> None:
        """Publish ``snap``; its grids must have the channel's shape. Raises MetadataTooLarge (nothing
        published) when its other fields do not fit the bound."""
        meta: dict[str, Any] = {}
        for f in fields(CObstacleSnapshot):
            if f.name in _GRIDS or f.name == "axes":
                continue
            meta[f.name] = getattr(snap, f.name)
        meta["has_occluded"] = snap.occluded is not None
        blob = pickle.dumps(meta, protocol=pickle.HIGHEST_PROTOCOL)
        if len(blob) > self.layout.meta_bytes:
            raise MetadataTooLarge(f"snapshot metadata {len(blob)} B > {self.layout.meta_bytes} B")
        if snap.occupied.shape != self.layout.shape:
            raise ValueError(f"snapshot grid {snap.occupied.shape} is not the channel's {self.layout.shape}")
        k = 1 - int(self._hdr[1])  # the slot readers are not told about
        mlen, occ, occl, mbuf = self._slots[k]
        self._lock.begin_write()
        occ[...] = snap.occupied
        if snap.occluded is not None:
            occl[...] = snap.occluded
        mbuf[:len(blob)] = np.frombuffer(blob, dtype=np.uint8)
        mlen[0] = len(blob)
        self._hdr[1] = k
        self._hdr[2] += 1
        self._lock.end_write()

    def write_status(self, status: dict[str, Any]) -> None:
        blob = pickle.dumps(status, protocol=pickle.HIGHEST_PROTOCOL)[: self.STATUS_BYTES]
        self._lock.begin_write()
        self._status[:len(blob)] = np.frombuffer(blob, dtype=np.uint8)
        self._hdr[3] = len(blob)
        self._lock.end_write()

    # ------------------------------------------------------------------ reader (loop process, not the loop)

    def read(self, axes: tuple[FloatArray, ...], after: int = 0) -> tuple[int, CObstacleSnapshot | None]:
        """(published count, the newest snapshot) when more than ``after`` were published, else (count, None).
        Copies out of shared memory, so the result stays valid whatever the writer does next."""
        if self.closed:
            return after, None
        for _ in range(1000):
            s0 = self._lock.value()
            if s0 & 1:
                time.sleep(0)
                continue
            count = int(self._hdr[2])
            if count <= after:
                return count, None
            k = int(self._hdr[1])
            mlen, occ, occl, mbuf = self._slots[k]
            n = int(mlen[0])
            occ_c, occl_c, blob = occ.copy(), occl.copy(), mbuf[:n].tobytes()
            if self._lock.value() != s0:
                continue
            meta = pickle.loads(blob)
            has_occl = meta.pop("has_occluded")
            return count, CObstacleSnapshot(occupied=occ_c, axes=axes, occluded=occl_c if has_occl else None, **meta)
        return after, None

    def read_status(self) -> dict[str, Any]:
        if self.closed:
            return {}
        for _ in range(1000):
            s0 = self._lock.value()
            if s0 & 1:
                time.sleep(0)
                continue
            n = int(self._hdr[3])
            blob = self._status[:n].tobytes()
            if self._lock.value() != s0:
                continue
            if n == 0:
                return {}
            status: dict[str, Any] = pickle.loads(blob)
            return status
        return {}

    @property
    def closed(self) -> bool:
        return not hasattr(self, "_lock")

    def close(self) -> None:
        if self.closed:
            return
        self._slots = []
        del self._hdr, self._status, self._lock  # the views must go before the block can be closed
        with contextlib.suppress(Exception):
            self.shm.close()
        if self._owner:
            with contextlib.suppress(FileNotFoundError):
                self.shm.unlink()


def q_history_for(rate_hz: float, n: int, shared: bool) -> QHistory:
    """About one second of (t, q) at the loop's rate: enough for a camera latency of several hundred ms."""
    size = max(16, int(rate_hz))
    return QHistory.create(size, n) if shared else QHistory.local(size, n)
