"""The static scene: a learned per-pixel background and configured boxes (docs/perception.md "Static scene").

Learned: ``BackgroundLearner`` takes frames of the empty cell (the arm may be in view and moving: its own
pixels, by the self-filter, are left out), and keeps per pixel the median depth and a noise band from the
median absolute deviation. A pixel seen in fewer than half of the frames is *unknown* background (0): any
obstacle there is dynamic. Stored like the arm depth cache: one ``.npz``, written to a temporary file and
renamed (atomic), with a format version, a key over everything that makes a pixel's depth mean the same
place (camera intrinsics, pose, image size, depth unit) and a CRC-32 per array. A missing, stale (another
camera pose, intrinsics or size) or corrupt file raises :class:`BackgroundProblem` with the reason; the
caller reports it and runs without it (every obstacle is then a body), never with it.

Configured: ``perception.static_boxes`` rendered once into a per-pixel depth (ray-box slabs).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from controller.config.perception import CameraConfig, PerceptionConfig, StaticBoxConfig
from controller.perception.camera_model import PinholeCamera

F32 = NDArray[np.float32]
FORMAT = 1
log = logging.getLogger(__name__)


class BackgroundProblem(Exception):
    """The background file is missing, stale or corrupt; the message says which."""


@dataclass(frozen=True)
class Background:
    depth: F32
    """Per pixel background depth (m); 0 where unknown."""
    band: F32
    """Per pixel half-width of the 'static' band (m)."""
    key: str
    frames: int
    created: float
    """Wall-clock time it was learned (s since the epoch)."""

    @property
    def known_fraction(self) -> float:
        return float((self.depth > 0).mean())


def background_key(cam: PinholeCamera, depth_unit_m: float) -> str:
    """Everything that makes a pixel's depth mean the same place: intrinsics, pose, size, unit, format."""
    blob = json.dumps({"format": FORMAT, "cam": [round(float(x), 9) for x in cam.key()],
                       "unit": round(depth_unit_m, 12)}).encode()
    return hashlib.sha256(blob).hexdigest()[:32]


def background_path(perception: PerceptionConfig, camera: CameraConfig) -> Path:
    if perception.background_file:
        return Path(os.path.expanduser(perception.background_file))
    return (Path(os.path.expanduser(perception.cache_dir))
            / f"background-{camera.name}-{camera.width}x{camera.height}.npz")


def _crc(a: NDArray[np.generic]) -> int:
    return zlib.crc32(np.ascontiguousarray(a).view(np.uint8).data)


def save_background(bg: Background, path: Path) -> None:
    arrays = {"depth": np.ascontiguousarray(bg.depth, dtype=np.float32),
              "band": np.ascontiguousarray(bg.band, dtype=np.float32)}
    meta = {"format": FORMAT, "key": bg.key, "frames": bg.frames, "created": bg.created,
            "shape": list(bg.depth.shape), "crc": {k: _crc(v) for k, v in arrays.items()}}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        np.savez(fh, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)  # type: ignore[arg-type]
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def load_background(path: Path, key: str, shape: tuple[int, int]) -> Background:
    """The background at ``path`` if its format, key, shape and checksums match; BackgroundProblem otherwise."""
    if not path.exists():
        raise BackgroundProblem(f"no background at {path} (learn one: softarm camera-background)")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            if meta.get("format") != FORMAT:
                raise BackgroundProblem(f"{path}: format {meta.get('format')} is not {FORMAT} (stale)")
            if meta.get("key") != key:
                raise BackgroundProblem(f"{path}: learned with another camera pose, intrinsics or depth unit (stale)")
            arr = {k: np.asarray(z[k]) for k in ("depth", "band")}
            for k, a in arr.items():
                if tuple(a.shape) != tuple(shape) or a.dtype != np.float32:
                    raise BackgroundProblem(f"{path}: {k} is {a.dtype}{a.shape}, not float32{shape} (stale)")
                if _crc(a) != meta["crc"][k]:
                    raise BackgroundProblem(f"{path}: checksum of {k} does not match (corrupt)")
            d, b = arr["depth"], arr["band"]
            if not (np.isfinite(d).all() and np.isfinite(b).all() and (d >= 0).all() and (b >= 0).all()):
                raise BackgroundProblem(f"{path}: non-finite or negative values (corrupt)")
            return Background(d, b, key, int(meta["frames"]), float(meta["created"]))
    except BackgroundProblem:
        raise
    except Exception as exc:  # truncated zip, bad JSON, missing member: all mean "corrupt"
        raise BackgroundProblem(f"{path}: unreadable ({type(exc).__name__}: {exc}) (corrupt)") from None


class BackgroundLearner:
    """Accumulates frames of the empty cell; :meth:`result` gives the median depth and its noise band."""

    def __init__(self, cam: PinholeCamera, depth_unit_m: float, noise_m: float, sigmas: float = 4.0,
                 max_frames: int = 300) -> None:
        self.cam, self.unit, self.noise, self.sigmas = cam, depth_unit_m, noise_m, sigmas
        self.max_frames = max_frames
        self._frames: list[F32] = []

    def add(self, depth_m: NDArray[np.floating], arm: NDArray[np.bool_] | None = None) -> None:
        """One frame in metres (0 invalid); ``arm``: the self-filter's pixels, left out."""
        d = np.asarray(depth_m, dtype=np.float32)
        if d.shape != (self.cam.height, self.cam.width):
            raise ValueError(f"frame is {d.shape[1]}x{d.shape[0]}, the camera is {self.cam.width}x{self.cam.height}")
        d = np.where(np.isfinite(d) & (d > 0), d, np.float32(np.nan))
        if arm is not None:
            d[arm] = np.nan
        if len(self._frames) < self.max_frames:
            self._frames.append(d)

    @property
    def frames(self) -> int:
        return len(self._frames)

    def result(self) -> Background:
        if len(self._frames) < 3:
            raise ValueError(f"a background needs at least 3 frames, got {len(self._frames)}")
        stack = np.stack(self._frames)
        seen = np.isfinite(stack).sum(axis=0)
        with np.errstate(all="ignore"):
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels: unknown, handled below
                med = np.nanmedian(stack, axis=0)
                mad = np.nanmedian(np.abs(stack - med[None]), axis=0)
        ok = (seen >= max(3, (len(self._frames) + 1) // 2)) & np.isfinite(med)
        sigma = np.maximum(1.4826 * np.nan_to_num(mad), self.noise)
        band = self.sigmas * sigma + 2.0 * self.unit
        depth = np.where(ok, med, 0.0).astype(np.float32)
        return Background(depth, np.where(ok, band, 0.0).astype(np.float32), background_key(self.cam, self.unit),
                          len(self._frames), time.time())


def render_boxes(cam: PinholeCamera, boxes: tuple[StaticBoxConfig, ...]) -> F32:
    """Per pixel depth of the nearest configured box (slab test on the pixel-centre ray); inf where none."""
    rays = cam.ray_dirs()
    out = np.full((cam.height, cam.width), np.inf, dtype=np.float64)
    o = cam.position
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / rays
        for b in boxes:
            t1 = (np.asarray(b.min_m) - o) * inv
            t2 = (np.asarray(b.max_m) - o) * inv
            t1 = np.where(np.isnan(t1), -np.inf, t1)
            t2 = np.where(np.isnan(t2), np.inf, t2)
            tmin = np.max(np.minimum(t1, t2), axis=-1)
            tmax = np.min(np.maximum(t1, t2), axis=-1)
            hit = (tmax >= np.maximum(tmin, 0.0))
            t = np.where(tmin > 0.0, tmin, 0.0)  # camera inside a box: everything is that box
            out = np.where(hit & (t < out), t, out)
    return out.astype(np.float32)


def load_background_for(cam: PinholeCamera, perception: PerceptionConfig,
                        camera: CameraConfig) -> tuple[Background | None, str | None]:
    """The configured background, or (None, reason) when it is stale or corrupt; (None, None) when there is
    none yet. A refused background is logged once and never used."""
    path = background_path(perception, camera)
    if not path.exists():
        return None, None
    try:
        return load_background(path, background_key(cam, camera.depth_unit_m), (cam.height, cam.width)), None
    except BackgroundProblem as exc:
        log.warning("background refused: %s", exc)
        return None, str(exc)
