"""Depth frame wire format, version 1 (docs/depth-wire.md): a 52-byte little-endian header + uint16 pixels.

Decoding never raises: a malformed frame is refused with a reason (counted by :class:`FrameDecoder`), so
a broken or hostile publisher cannot stop the service.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections import Counter
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

MAGIC = b"SADF"
VERSION = 1
# magic, version, header bytes, camera id (16 bytes, UTF-8, NUL padded), sequence, capture time (s, Unix),
# width, height, depth unit (m per count), payload CRC-32
HEADER = struct.Struct("<4sHH16sQdHHfI")
HEADER_SIZE = HEADER.size  # 52
MAX_DIM = 4096
REASONS = ("truncated", "magic", "version", "non_finite", "bad_dims", "wrong_size", "crc")


@dataclass(frozen=True)
class DepthFrame:
    camera: str
    seq: int
    stamp: float
    """Capture time, seconds since the Unix epoch (the camera host's CLOCK_REALTIME)."""
    depth_unit_m: float
    counts: NDArray[np.uint16]
    """(H, W) depth counts; 0 = invalid."""

    @property
    def width(self) -> int:
        return int(self.counts.shape[1])

    @property
    def height(self) -> int:
        return int(self.counts.shape[0])

    def metres(self) -> NDArray[np.float32]:
        return self.counts.astype(np.float32) * np.float32(self.depth_unit_m)


def encode_frame(frame: DepthFrame) -> bytes:
    counts = np.ascontiguousarray(frame.counts, dtype="<u2")
    if counts.ndim != 2:
        raise ValueError("depth frame must be a 2-D array")
    payload = counts.tobytes()
    cam = frame.camera.encode()[:16]
    head = HEADER.pack(MAGIC, VERSION, HEADER_SIZE, cam, frame.seq & 0xFFFFFFFFFFFFFFFF, float(frame.stamp),
                       counts.shape[1], counts.shape[0], float(frame.depth_unit_m), zlib.crc32(payload))
    return head + payload


def decode_frame(buf: bytes | bytearray | memoryview) -> tuple[DepthFrame | None, str]:
    """(frame, "") or (None, reason) with reason in :data:`REASONS`."""
    mv = memoryview(buf)
    if len(mv) < 8:
        return None, "truncated"
    if bytes(mv[:4]) != MAGIC:
        return None, "magic"
    version, hlen = struct.unpack_from("<HH", mv, 4)
    if version != VERSION:
        return None, "version"
    if hlen != HEADER_SIZE or len(mv) < HEADER_SIZE:
        return None, "truncated" if len(mv) < HEADER_SIZE else "version"
    _, _, _, cam, seq, stamp, w, h, unit, crc = HEADER.unpack_from(mv, 0)
    if not (math.isfinite(stamp) and math.isfinite(unit)) or unit <= 0.0:
        return None, "non_finite"
    if not (0 < w <= MAX_DIM and 0 < h <= MAX_DIM):
        return None, "bad_dims"
    want = HEADER_SIZE + 2 * w * h
    if len(mv) < want:
        return None, "truncated"
    if len(mv) != want:
        return None, "wrong_size"
    payload = mv[HEADER_SIZE:]
    if zlib.crc32(payload) != crc:
        return None, "crc"
    counts = np.frombuffer(payload, dtype="<u2").reshape(h, w).astype(np.uint16)
    return DepthFrame(cam.rstrip(b"\0").decode(errors="replace"), seq, stamp, unit, counts), ""


class FrameDecoder:
    """Decodes frames and counts refusals by reason (what the service reports as telemetry)."""

    def __init__(self, expect_size: tuple[int, int] | None = None) -> None:
        self.expect_size = expect_size
        """(width, height) the consumer needs; other sizes are refused as "bad_dims"."""
        self.rejected: Counter[str] = Counter()
        self.accepted = 0

    def decode(self, buf: bytes | bytearray | memoryview) -> DepthFrame | None:
        try:
            frame, reason = decode_frame(buf)
        except Exception:  # a bug here must not stop the service either
            frame, reason = None, "truncated"
        if frame is not None and self.expect_size and (frame.width, frame.height) != self.expect_size:
            frame, reason = None, "bad_dims"
        if frame is None:
            self.rejected[reason] += 1
            return None
        self.accepted += 1
        return frame


def depth_key(robot: str, camera: str) -> str:
    return f"softarm/{robot}/camera/{camera}/depth"
