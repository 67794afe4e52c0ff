"""Intel RealSense depth through librealsense (``pyrealsense2``, the optional extra ``softarm[realsense]``).

What OpenCV's capture cannot give and this source does:

- the device's own **intrinsics and depth scale** (``stream_intrinsics``), turned into the perception
  image's (after :class:`Decimation`) so the configuration can be checked against them (and written);
- **decimation** of the configured mode (e.g. 848×480 or 424×240 at 30/60/90 Hz) to the perception size:
  a centred crop to the target aspect, then the *nearest valid* depth of each k×k block (0 only when the
  whole block is invalid). The minimum, not the median or a subsample: a thin obstacle that covers part of
  a block must survive (fail safe); the arm's own edges grow by at most half a block, inside the
  self-filter's pad;
- **timestamps** on the host's clock (CLOCK_REALTIME, what the depth wire carries): a frame stamped by the
  device's hardware clock is mapped with the offset measured by querying the device clock
  (``get_device_time_ms``, bracketed by host reads; the least round trip of a few), re-measured every
  few seconds; without that query (recordings, software devices) the offset is the minimum of host arrival
  minus device time over a sliding window, which puts the fastest delivery at zero latency. Frames already
  stamped on the host clock (``global_time``, ``system_time``) are taken as they are;
- per frame **exposure** (metadata ``actual_exposure``, µs, when the firmware sends it) and **latency**
  (host arrival − capture), summarised by :meth:`RealSenseSource.stats`.

The spec after ``realsense`` selects the device: nothing (the first one), a serial number, or a recording
(a path ending in ``.bag`` or ``.db3``) played through the same ``rs.pipeline``.
"""

from __future__ import annotations

import contextlib
import math
import re
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .sources import Counts, SourceError

MODE = re.compile(r"^\s*(\d+)\s*x\s*(\d+)\s*@\s*(\d+(?:\.\d+)?)\s*$")


def import_rs() -> Any:
    """``pyrealsense2``, or a :class:`SourceError` that says how to get it."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise SourceError(
            "the realsense source needs pyrealsense2 (Intel librealsense's Python wrapper): "
            "pip install 'softarm[realsense]'; it loads libusb-1.0 (Debian/Ubuntu: apt-get install libusb-1.0-0) "
            f"[{exc}]") from None
    return rs


def parse_mode(mode: str, default: tuple[int, int, float]) -> tuple[int, int, float]:
    """``WxH@FPS`` (e.g. ``848x480@30``) -> (W, H, FPS); empty -> ``default``."""
    if not mode.strip():
        return default
    m = MODE.match(mode)
    if not m:
        raise SourceError(f"depth mode {mode!r}: expected WIDTHxHEIGHT@FPS, e.g. 848x480@30")
    return int(m.group(1)), int(m.group(2)), float(m.group(3))


@dataclass(frozen=True)
class Decimation:
    """Centred crop to ``k * out`` pixels, then the nearest valid depth per k×k block."""

    k: int
    x0: int
    y0: int
    out_width: int
    out_height: int

    def apply(self, counts: NDArray[np.uint16]) -> Counts:
        h, w, k = self.out_height, self.out_width, self.k
        crop = counts[self.y0:self.y0 + h * k, self.x0:self.x0 + w * k]
        if k == 1:
            return np.ascontiguousarray(crop, dtype=np.uint16)
        c = crop.astype(np.uint32)
        c[c == 0] = 0x10000  # invalid: larger than any count, so the block minimum prefers a valid one
        m = c.reshape(h, k, w, k).min(axis=(1, 3))
        m[m == 0x10000] = 0
        return m.astype(np.uint16)

    def intrinsics(self, fx: float, fy: float, cx: float, cy: float) -> tuple[float, float, float, float]:
        """The perception image's (fx, fy, cx, cy): block (i, j) is centred on device pixel k*i + (k-1)/2."""
        k = self.k
        return fx / k, fy / k, (cx - self.x0 - (k - 1) / 2.0) / k, (cy - self.y0 - (k - 1) / 2.0) / k


def plan_decimation(dev_w: int, dev_h: int, out_w: int, out_h: int) -> Decimation:
    k = min(dev_w // out_w, dev_h // out_h)
    if k < 1:
        raise SourceError(f"the depth mode {dev_w}x{dev_h} is smaller than the perception image {out_w}x{out_h}")
    return Decimation(k, (dev_w - out_w * k) // 2, (dev_h - out_h * k) // 2, out_w, out_h)


@dataclass(frozen=True)
class DeviceIntrinsics:
    """What the device says about its depth stream, and the perception image derived from it."""

    name: str
    serial: str
    width: int
    height: int
    fps: float
    fx: float
    fy: float
    cx: float
    cy: float
    model: str
    coeffs: tuple[float, ...]
    depth_scale_m: float
    decimation: Decimation

    def perception(self) -> dict[str, float]:
        """camera: keys of the decimated image (width, height, fx_px, fy_px, cx_px, cy_px, depth_unit_m)."""
        fx, fy, cx, cy = self.decimation.intrinsics(self.fx, self.fy, self.cx, self.cy)
        return {"width": self.decimation.out_width, "height": self.decimation.out_height, "fx_px": fx, "fy_px": fy,
                "cx_px": cx, "cy_px": cy, "depth_unit_m": self.depth_scale_m}


class ClockMapper:
    """Device timestamps (ms, device clock) -> host CLOCK_REALTIME seconds (see the module docstring)."""

    def __init__(self, window_s: float = 10.0, query: Callable[[], float] | None = None,
                 host: Callable[[], float] = time.time, requery_s: float = 5.0) -> None:
        self.window_s = window_s
        self.query = query
        self.host = host
        self.requery_s = requery_s
        self._pairs: deque[tuple[float, float]] = deque()
        self._last_dev: float | None = None
        self._queried_offset: float | None = None
        self._queried_at = -math.inf
        self.offset_s = math.nan
        """host − device clock (s), as used for the newest frame."""
        self.source = "none"
        """How the offset was measured: 'device-query' or 'min-delay'."""
        self.resyncs = 0

    def _measure(self) -> None:
        if self.query is None:
            return
        best: tuple[float, float] | None = None
        try:
            for _ in range(5):
                h0 = self.host()
                d = float(self.query()) / 1e3
                h1 = self.host()
                if best is None or h1 - h0 < best[0]:
                    best = (h1 - h0, 0.5 * (h0 + h1) - d)
        except Exception:  # the device (a recording, a software device) cannot tell its time
            self.query = None
            return
        if best is not None and best[0] < 0.01:
            self._queried_offset = best[1]
            self._queried_at = self.host()

    def map(self, dev_ms: float, arrival_s: float) -> float:
        dev = dev_ms / 1e3
        if self._last_dev is not None and dev < self._last_dev - 1.0:  # clock wrapped or device reset
            self._pairs.clear()
            self._queried_offset = None
            self.resyncs += 1
        self._last_dev = dev
        if self.query is not None and arrival_s - self._queried_at > self.requery_s:
            self._measure()
        if self._queried_offset is not None:
            self.offset_s, self.source = self._queried_offset, "device-query"
            return dev + self._queried_offset
        self._pairs.append((dev, arrival_s - dev))
        while self._pairs and self._pairs[0][0] < dev - self.window_s:
            self._pairs.popleft()
        self.offset_s, self.source = min(o for _, o in self._pairs), "min-delay"
        return dev + self.offset_s


@dataclass(frozen=True)
class FrameInfo:
    number: int
    capture_s: float
    """Capture time on the host's CLOCK_REALTIME."""
    latency_ms: float
    """Host arrival − capture."""
    exposure_us: float
    """NaN when the device does not send the metadata."""
    domain: str
    device_ms: float = math.nan
    """The device's own timestamp (ms, its clock domain), as librealsense gave it."""


class RealSenseSource:
    """The depth stream of one RealSense device (or recording) as decimated uint16 count images."""

    def __init__(self, spec: str, out_size: tuple[int, int], mode: tuple[int, int, float], *, loop: bool = False,
                 rs: Any = None, host: Callable[[], float] = time.time, timeout_ms: int = 2000) -> None:
        self.rs = rs if rs is not None else import_rs()
        self.spec = spec
        self.host = host
        self.timeout_ms = timeout_ms
        rs = self.rs
        w, h, fps = mode
        self.playback = spec.endswith((".bag", ".db3"))
        self.pipe = rs.pipeline()
        cfg = rs.config()
        if self.playback:
            if not Path(spec).exists():
                raise SourceError(f"realsense recording {spec}: no such file")
            cfg.enable_device_from_file(spec, repeat_playback=loop)
        elif spec:
            cfg.enable_device(spec)
        cfg.enable_stream(rs.stream.depth, w, h, rs.format.z16, int(round(fps)))
        try:
            profile = self.pipe.start(cfg)
        except RuntimeError as exc:
            what = f"recording {spec}" if self.playback else f"device {spec or '(first found)'}"
            raise SourceError(f"realsense {what}: cannot start a {w}x{h}@{fps:g} depth stream ({exc}); "
                              "check the cable (USB 3), `rs-enumerate-devices` for the modes it offers, or the "
                              "serial number") from None
        dev = profile.get_device()
        # a recording plays in real time (librealsense's default), like the camera it came from: the same
        # device-clock mapping and newest-frame reading apply
        sensor = dev.first_depth_sensor()
        stream = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        i = stream.get_intrinsics()
        coeffs = tuple(float(c) for c in i.coeffs)
        if any(abs(c) > 1e-6 for c in coeffs):
            self.pipe.stop()
            raise SourceError(f"realsense depth stream has lens distortion {coeffs} ({i.model}); the pinhole model "
                              "here needs a rectified depth stream (every D400/D500 depth stream is)")
        self.intrinsics = DeviceIntrinsics(
            _info(rs, dev, "name"), _info(rs, dev, "serial_number"), int(i.width), int(i.height),
            float(stream.fps()), float(i.fx), float(i.fy), float(i.ppx), float(i.ppy), str(i.model), coeffs,
            float(sensor.get_depth_scale()), plan_decimation(int(i.width), int(i.height), *out_size))
        query = None if self.playback else getattr(dev, "get_device_time_ms", None)
        self.clock = ClockMapper(query=query, host=host)
        self.frames = 0
        self.dropped = 0
        self.last: FrameInfo | None = None
        self._lat: deque[float] = deque(maxlen=300)
        self._exp: deque[float] = deque(maxlen=300)

    def read(self) -> tuple[Counts, FrameInfo]:
        """The newest frame (older queued ones are dropped and counted), decimated, with its timing."""
        rs = self.rs
        try:
            fs = self.pipe.wait_for_frames(self.timeout_ms)
        except RuntimeError as exc:
            raise SourceError(f"realsense {self.spec or 'device'}: no frame within {self.timeout_ms} ms ({exc})") \
                from None
        while True:  # never publish a stale frame when the driver fell behind the device
            nxt = self.pipe.poll_for_frames()
            if not nxt:
                break
            fs = nxt
            self.dropped += 1
        arrival = self.host()
        depth = fs.get_depth_frame()
        raw = np.asanyarray(depth.get_data())
        counts = self.intrinsics.decimation.apply(raw)
        domain = depth.get_frame_timestamp_domain()
        ts = float(depth.get_timestamp())
        if domain == rs.timestamp_domain.hardware_clock or self.playback:
            capture = self.clock.map(ts, arrival)
        else:  # global_time / system_time: librealsense already put it on the host clock
            capture = ts / 1e3
        exp = math.nan
        key = rs.frame_metadata_value.actual_exposure
        if depth.supports_frame_metadata(key):
            exp = float(depth.get_frame_metadata(key))
        info = FrameInfo(int(depth.get_frame_number()), capture, 1e3 * (arrival - capture), exp,
                         str(domain).rsplit(".", 1)[-1], ts)
        self.frames += 1
        self.last = info
        self._lat.append(info.latency_ms)
        if math.isfinite(exp):
            self._exp.append(exp)
        return counts, info

    def __iter__(self) -> Iterator[Counts]:
        while True:
            try:
                counts, _ = self.read()
            except SourceError:
                if self.playback:
                    return  # the recording ended
                raise
            yield counts

    def stats(self) -> dict[str, Any]:
        lat = np.asarray(self._lat) if self._lat else np.array([math.nan])
        i = self.intrinsics
        return {
            "device": i.name, "serial": i.serial, "mode": f"{i.width}x{i.height}@{i.fps:g}",
            "decimation": i.decimation.k, "depth_scale_m": i.depth_scale_m, "frames": self.frames,
            "dropped": self.dropped, "latency_ms_p50": float(np.nanpercentile(lat, 50)),
            "latency_ms_p99": float(np.nanpercentile(lat, 99)),
            "exposure_us": float(np.median(self._exp)) if self._exp else None,
            "clock_offset_ms": 1e3 * self.clock.offset_s if math.isfinite(self.clock.offset_s) else None,
            "clock_source": self.clock.source, "clock_resyncs": self.clock.resyncs,
            "timestamp_domain": self.last.domain if self.last else None,
        }

    def close(self) -> None:
        with contextlib.suppress(Exception):  # already stopped
            self.pipe.stop()


def _info(rs: Any, dev: Any, what: str) -> str:
    key = getattr(rs.camera_info, what)
    try:
        return str(dev.get_info(key)) if dev.supports(key) else ""
    except RuntimeError:
        return ""

