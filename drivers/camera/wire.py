"""Depth frame wire format, version 1 (docs/depth-wire.md): a 52-byte little-endian header + uint16 pixels.

Decoding never raises: a malformed frame is refused with a reason (counted by :class:`FrameDecoder`), so
a broken or hostile publisher cannot stop the service. Everything that can be refused from the length and
the header is refused before the payload is touched: a consumer that knows the frame size it needs checks
the length first (:meth:`FrameDecoder.check_length`, on the transport's buffer before it is copied), and the
declared size is compared with the expected one before the CRC is computed — a 32 MiB frame costs no CRC,
no copy, no allocation.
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


def frame_size(width: int, height: int) -> int:
    """Bytes of a version-1 frame of ``width`` x ``height`` pixels."""
    return HEADER_SIZE + 2 * width * height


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


def decode_frame(buf: bytes | bytearray | memoryview, expect_size: tuple[int, int] | None = None
                 ) -> tuple[DepthFrame | None, str]:
    """(frame, "") or (None, reason) with reason in :data:`REASONS`. With ``expect_size`` (width, height) a
    frame declaring another size is refused as "bad_dims" from its header, before its CRC."""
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
    if expect_size is not None and (w, h) != expect_size:
        return None, "bad_dims"
    want = frame_size(w, h)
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

    def check_length(self, n: int) -> bool:
        """False (counted) when a buffer of ``n`` bytes cannot be a frame of the expected size: "truncated"
        when shorter than a header, "wrong_size" otherwise. Call it on the transport's length before copying."""
        if self.expect_size is None:
            return True
        if n == frame_size(*self.expect_size):
            return True
        self.rejected["truncated" if n < HEADER_SIZE else "wrong_size"] += 1
        return False

    def decode(self, buf: bytes | bytearray | memoryview) -> DepthFrame | None:
        try:
            frame, reason = decode_frame(buf, self.expect_size)
        except Exception:  # a bug here must not stop the service either
            frame, reason = None, "truncated"
        if frame is None:
            self.rejected[reason] += 1
            return None
        self.accepted += 1
        return frame


def depth_key(robot: str, camera: str) -> str:
    return f"softarm/{robot}/camera/{camera}/depth"
