"""The low-rate monitoring picture of the C-obstacle: packed, compressed occupancy and occlusion bits.

Payload on ``softarm/<robot>/perception/occupancy`` (docs/depth-wire.md, "occupancy picture"):
a 36-byte little-endian header then zlib(packbits(occupied) + packbits(occluded)), C order.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.perception.cobstacle import CObstacleSnapshot

MAGIC = b"SAOC"
VERSION = 1
# magic, version, ndim, grid sizes (3 x u16, unused = 0), seq, stamp (Unix s), min distance (m, NaN = none)
HEADER = struct.Struct("<4sHH3HxxQdf")


@dataclass(frozen=True)
class Picture:
    seq: int
    stamp: float
    min_distance_m: float | None
    occupied: NDArray[np.bool_]
    occluded: NDArray[np.bool_]

    def slices(self, axis: int = 2) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """2-D views for drawing: any occupied / occluded cell along ``axis`` (default q3)."""
        return np.asarray(self.occupied.any(axis=axis)), np.asarray(self.occluded.any(axis=axis))


def encode_picture(snap: CObstacleSnapshot, stamp_unix: float) -> bytes:
    shape = snap.occupied.shape
    if len(shape) > 3:
        raise ValueError("pictures are for up to 3-D grids")
    dims = (*shape, *([0] * (3 - len(shape))))
    occl = snap.occluded if snap.occluded is not None else np.zeros(shape, dtype=bool)
    seen = snap.occupied & ~occl  # under the default grey policy occupied includes the grey cells: draw them grey
    bits = np.packbits(seen.ravel()).tobytes() + np.packbits(occl.ravel()).tobytes()
    md = float("nan") if snap.min_distance_m is None else float(snap.min_distance_m)
    return HEADER.pack(MAGIC, VERSION, len(shape), *dims, snap.seq, stamp_unix, md) + zlib.compress(bits, 1)


def decode_picture(buf: bytes) -> Picture:
    magic, version, ndim, g0, g1, g2, seq, stamp, md = HEADER.unpack_from(buf, 0)
    if magic != MAGIC or version != VERSION or not 1 <= ndim <= 3:
        raise ValueError("not an occupancy picture of a known version")
    shape = tuple((g0, g1, g2)[:ndim])
    n = int(np.prod(shape))
    raw = np.frombuffer(zlib.decompress(buf[HEADER.size:]), dtype=np.uint8)
    nb = (n + 7) // 8
    occ = np.unpackbits(raw[:nb])[:n].reshape(shape).astype(bool)
    occl = np.unpackbits(raw[nb:2 * nb])[:n].reshape(shape).astype(bool)
    return Picture(seq, stamp, None if np.isnan(md) else float(md), occ, occl)


def picture_key(robot: str) -> str:
    return f"softarm/{robot}/perception/occupancy"
