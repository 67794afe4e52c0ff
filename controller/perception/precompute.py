"""Precomputed arm depth maps as a per-link tiled index, built once and cached on disk.

The inverted index of docs/design.md#perception (pixel -> poses, sorted by depth) costs one entry per pixel
per pose even when a whole neighbourhood agrees; here each link's poses are grouped per image tile with far/near bounds,
so a tile that is uniformly in front of (or behind, or far from) the arm is decided per pose-in-tile, and
only mixed tiles look at single pixels. Far depth is stored as uint16 counts of ``unit`` metres (rounded
up), thickness far - near as uint8 counts of ``unit*tscale`` (rounded up, so near rounds down): every
rounding makes the C-obstacle larger, never smaller.
The cache file is keyed by a hash of the arm geometry, camera, grid and image size; a file whose key,
format or checksums do not match is reported and rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.config import Config
from controller.config.perception import CameraConfig
from controller.control.arm_model import ArmModel
from controller.perception.arm_depth import ArmGeometry
from controller.perception.camera_model import PinholeCamera
from controller.perception.index_build import count_tiles, fill_tiles

log = logging.getLogger(__name__)

FORMAT = 4
CHUNK = 8192
Progress = Callable[[int, int], None]
"""progress(done, total) in poses, summed over links and both passes."""


ARRAYS = ("eptr", "epix", "efar", "ethick", "gptr", "gcfg", "gcnt", "gfmin", "gfmax", "gnmin", "gnmax", "tmaxfar",
          "tminfar", "tminnear", "tmaxnear")


@dataclass(frozen=True)
class LinkIndex:
    """One link's poses per image tile: groups (tile, pose) with bounds, then the group's pixel entries."""

    eptr: NDArray[np.int64]
    """(T + 1,) offsets of each tile's pixel entries."""
    epix: NDArray[np.uint8]
    """Pixel within its tile (row-major, tile x tile)."""
    efar: NDArray[np.uint16]
    """Far depth in counts of ``unit`` (rounded up)."""
    ethick: NDArray[np.uint8]
    """far - near in counts of ``unit * tscale`` (rounded up)."""
    gptr: NDArray[np.int64]
    """(T + 1,) offsets of each tile's groups."""
    gcfg: NDArray[np.uint32]
    """Flat pose index of the group in the link's G^l grid."""
    gcnt: NDArray[np.uint8]
    """Number of pixel entries of the group (they follow the previous group's)."""
    gfmin: NDArray[np.uint16]
    gfmax: NDArray[np.uint16]
    gnmin: NDArray[np.uint16]
    gnmax: NDArray[np.uint16]
    tmaxfar: NDArray[np.int64]
    """(T,) deepest far count per tile, -1 where no pose covers it."""
    tminfar: NDArray[np.int64]
    tminnear: NDArray[np.int64]
    tmaxnear: NDArray[np.int64]
    """(T,) the other bounds over the tile's entries, so a tile can be decided for all its poses at once."""
    poses: int

    @property
    def entries(self) -> int:
        return int(self.efar.shape[0])

    @property
    def groups(self) -> int:
        return int(self.gcfg.shape[0])

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, name).nbytes for name in ARRAYS)


@dataclass(frozen=True)
class ArmDepthIndex:
    key: str
    grid: int
    width: int
    height: int
    tile: int
    unit: float
    """Metres per far count."""
    tscale: int
    """Far counts per thickness count."""
    links: tuple[LinkIndex, ...]

    @property
    def nbytes(self) -> int:
        return sum(li.nbytes for li in self.links)

    @property
    def entries(self) -> int:
        return sum(li.entries for li in self.links)

    @property
    def tiles_x(self) -> int:
        return (self.width + self.tile - 1) // self.tile

    @property
    def tiles(self) -> int:
        return self.tiles_x * ((self.height + self.tile - 1) // self.tile)


def tile_size(cam: PinholeCamera) -> int:
    """4 px tiles up to 160x120 (a link is ~4 px wide there), 8 px above, so a tile holds ~1 link width."""
    return 4 if cam.pixels <= 160 * 120 else 8  # a power of two (the scan relies on it)


def cache_key(geom: ArmGeometry, cam: PinholeCamera) -> str:
    blob = json.dumps({"format": FORMAT, "geom": geom.key(), "cam": cam.key(), "tile": tile_size(cam)}).encode()
    return hashlib.sha256(blob).hexdigest()[:24]


def build_index(geom: ArmGeometry, cam: PinholeCamera, progress: Progress | None = None) -> ArmDepthIndex:
    segs = [geom.link_segments(link) for link in range(geom.arm.n)]
    tile = tile_size(cam)
    tiles = ((cam.width + tile - 1) // tile) * ((cam.height + tile - 1) // tile)
    total = 2 * sum(s.shape[0] for s in segs)
    done = 0
    cam_args = (cam.position, cam.rotation, cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height, tile)
    counts = [np.zeros(tiles, dtype=np.int64) for _ in segs]
    gcounts = [np.zeros(tiles, dtype=np.int64) for _ in segs]
    fmax = tmax = 0.0
    for link, s in enumerate(segs):
        r = float(geom.model_radius[link])
        last = np.full(tiles, -1, dtype=np.int64)
        for k in range(0, s.shape[0], CHUNK):
            f, t = count_tiles(*cam_args, np.ascontiguousarray(s[k:k + CHUNK]), r, k, counts[link], gcounts[link],
                               last)
            fmax, tmax = max(fmax, f), max(tmax, t)
            done += min(CHUNK, s.shape[0] - k)
            if progress:
                progress(done, total)
    unit = max(0.25e-3, fmax * 1.001 / 65535.0)
    tscale = max(1, math.ceil(tmax / unit / 254.0))
    links = []
    for link, s in enumerate(segs):
        r = float(geom.model_radius[link])
        eptr = np.zeros(tiles + 1, dtype=np.int64)
        np.cumsum(counts[link], out=eptr[1:])
        gptr = np.zeros(tiles + 1, dtype=np.int64)
        np.cumsum(gcounts[link], out=gptr[1:])
        n, ng = int(eptr[-1]), int(gptr[-1])
        e: dict[str, Any] = {"epix": np.empty(n, dtype=np.uint8), "efar": np.empty(n, dtype=np.uint16),
             "ethick": np.empty(n, dtype=np.uint8)}
        g: dict[str, Any] = {"gcfg": np.empty(ng, dtype=np.uint32), "gcnt": np.empty(ng, dtype=np.uint8),
             **{name: np.empty(ng, dtype=np.uint16) for name in ("gfmin", "gfmax", "gnmin", "gnmax")}}
        tb = {"tmaxfar": np.full(tiles, -1, dtype=np.int64), "tminfar": np.full(tiles, 1 << 40, dtype=np.int64),
              "tminnear": np.full(tiles, 1 << 40, dtype=np.int64), "tmaxnear": np.full(tiles, -1, dtype=np.int64)}
        cursor, gcursor = eptr[:-1].copy(), gptr[:-1].copy()
        last = np.full(tiles, -1, dtype=np.int64)
        for k in range(0, s.shape[0], CHUNK):
            fill_tiles(*cam_args, np.ascontiguousarray(s[k:k + CHUNK]), r, k, cursor, gcursor, last,
                       e["epix"], e["efar"], e["ethick"], g["gcfg"], g["gcnt"], g["gfmin"], g["gfmax"], g["gnmin"],
                       g["gnmax"], tb["tmaxfar"], tb["tminfar"], tb["tminnear"], tb["tmaxnear"], unit, tscale)
            done += min(CHUNK, s.shape[0] - k)
            if progress:
                progress(done, total)
        links.append(LinkIndex(eptr, e["epix"], e["efar"], e["ethick"], gptr, g["gcfg"], g["gcnt"], g["gfmin"],
                               g["gfmax"], g["gnmin"], g["gnmax"], tb["tmaxfar"], tb["tminfar"], tb["tminnear"],
                               tb["tmaxnear"], s.shape[0]))
    return ArmDepthIndex(cache_key(geom, cam), geom.grid, cam.width, cam.height, tile, unit, tscale, tuple(links))


# ---------------------------------------------------------------------------------------------- cache

class CacheProblem(Exception):
    """The cache file is missing, stale or corrupt; the message says which."""


def cache_path(cfg: Config, camera: CameraConfig | None = None) -> Path:
    """Where the index of ``camera`` (default: the first camera) is cached: one file per camera."""
    cam = cfg.camera if camera is None else camera
    return (Path(os.path.expanduser(cfg.perception.cache_dir))
            / f"armdepth-{cam.name}-g{cfg.perception.grid}-{cam.width}x{cam.height}.npz")


def _crc(a: NDArray[np.generic]) -> int:
    return zlib.crc32(np.ascontiguousarray(a).view(np.uint8).data)


def save_index(index: ArmDepthIndex, path: Path) -> None:
    arrays: dict[str, NDArray[np.generic]] = {}
    for i, li in enumerate(index.links):
        for name in ARRAYS:
            arrays[f"l{i}_{name}"] = getattr(li, name)
    meta = {"format": FORMAT, "key": index.key, "grid": index.grid, "width": index.width, "height": index.height,
            "tile": index.tile, "unit": index.unit, "tscale": index.tscale, "poses": [li.poses for li in index.links],
            "crc": {k: _crc(v) for k, v in arrays.items()}}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        np.savez(fh, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)  # type: ignore[arg-type]
    os.replace(tmp, path)


def cached_key(path: Path) -> str | None:
    """The key a cache file was built with (None: no file, or unreadable)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            key = json.loads(bytes(z["meta"]).decode()).get("key")
            return str(key) if key is not None else None
    except Exception:  # missing or corrupt: load_or_build reports and rebuilds it
        return None


def load_index(path: Path, key: str) -> ArmDepthIndex:
    """The cached index at ``path`` if its key and checksums match; :class:`CacheProblem` otherwise."""
    if not path.exists():
        raise CacheProblem(f"no cache at {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            if meta.get("format") != FORMAT:
                raise CacheProblem(f"{path}: format {meta.get('format')} is not {FORMAT} (stale)")
            if meta.get("key") != key:
                raise CacheProblem(f"{path}: built for another geometry/camera/grid (stale)")
            links = []
            for i, poses in enumerate(meta["poses"]):
                arr = {name: z[f"l{i}_{name}"] for name in ARRAYS}
                for name, a in arr.items():
                    if _crc(a) != meta["crc"][f"l{i}_{name}"]:
                        raise CacheProblem(f"{path}: checksum of l{i}_{name} does not match (corrupt)")
                links.append(LinkIndex(**arr, poses=int(poses)))
            return ArmDepthIndex(key, int(meta["grid"]), int(meta["width"]), int(meta["height"]), int(meta["tile"]),
                                 float(meta["unit"]), int(meta["tscale"]), tuple(links))
    except CacheProblem:
        raise
    except Exception as exc:  # truncated zip, bad JSON, missing member: all mean "corrupt"
        raise CacheProblem(f"{path}: unreadable ({type(exc).__name__}: {exc}) (corrupt)") from None


def geometry_from_config(cfg: Config, camera: CameraConfig | None = None) -> tuple[ArmGeometry, PinholeCamera]:
    cam = PinholeCamera.from_config(cfg.camera if camera is None else camera)
    geom = ArmGeometry.build(ArmModel.from_config(cfg.robot), cfg.perception.grid)
    return geom, cam


def load_or_build(cfg: Config, progress: Progress | None = None, *, force: bool = False,
                  say: Callable[[str], None] = log.warning, camera: CameraConfig | None = None) -> ArmDepthIndex:
    """The cached index for ``cfg`` (and ``camera``, default the first), rebuilt (and saved) when missing,
    stale or corrupt."""
    geom, cam = geometry_from_config(cfg, camera)
    key = cache_key(geom, cam)
    path = cache_path(cfg, camera)
    if not force:
        try:
            return load_index(path, key)
        except CacheProblem as exc:
            if path.exists():
                say(f"arm depth cache: {exc}; rebuilding")
            else:
                log.info("arm depth cache: %s; building", exc)
    t0 = time.perf_counter()
    index = build_index(geom, cam, progress)
    try:
        save_index(index, path)
    except OSError as exc:
        say(f"arm depth cache: cannot write {path} ({exc.strerror}); using it from memory")
    log.info("arm depth index built in %.1f s (%d entries, %.0f MB)", time.perf_counter() - t0, index.entries,
             index.nbytes / 1e6)
    return index
