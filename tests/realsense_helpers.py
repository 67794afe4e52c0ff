"""RealSense test material without hardware.

- :func:`write_recording`: a real librealsense recording written through ``rs.software_device`` and
  ``rs.recorder`` (frames injected with chosen intrinsics, depth scale, hardware-clock timestamps and exposure
  metadata), which ``rs.pipeline`` then plays back through ``config.enable_device_from_file`` — the same
  pipeline calls a connected camera goes through.
- :class:`FakeRS`: a **fake** of the few pyrealsense2 calls the driver makes, for driver logic librealsense
  playback cannot exercise (a device clock to query, frames queued behind the reader, lens distortion) and for
  machines where pyrealsense2 cannot load. It is not librealsense.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np


def rs_or_skip() -> Any:
    import pytest

    try:
        import pyrealsense2 as rs
    except ImportError as exc:  # not installed, or libusb-1.0 missing on this machine
        pytest.skip(f"pyrealsense2 cannot be imported here: {exc}")
    return rs


def write_recording(path: Path, frames: Sequence[np.ndarray], *, fx: float, fy: float, cx: float, cy: float,
                    depth_scale: float, fps: int = 30, t0_ms: float | None = None,
                    exposure_us: float = 8000.0, serial: str = "000000000001") -> Path:
    rs = rs_or_skip()
    h, w = frames[0].shape
    sd = rs.software_device()
    sd.register_info(rs.camera_info.name, "softarm test D435")
    sd.register_info(rs.camera_info.serial_number, serial)
    sensor = sd.add_sensor("Stereo Module")
    intr = rs.intrinsics()
    intr.width, intr.height, intr.ppx, intr.ppy, intr.fx, intr.fy = w, h, cx, cy, fx, fy
    intr.model = rs.distortion.brown_conrady
    intr.coeffs = [0.0] * 5
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp = rs.stream.depth, 0, 0, w, h, fps, 2
    vs.fmt, vs.intrinsics = rs.format.z16, intr
    prof = sensor.add_video_stream(vs, True)
    sensor.add_read_only_option(rs.option.depth_units, depth_scale)
    rec = rs.recorder(str(path), sd)
    rsens = rec.query_sensors()[0]
    rsens.open(prof)
    rsens.start(lambda f: None)
    t0 = time.time() * 1e3 - 1e6 if t0_ms is None else t0_ms  # a device clock: not the host's
    keep = []
    for i, img in enumerate(frames):
        f = rs.software_video_frame()
        buf = np.ascontiguousarray(img, dtype=np.uint16)
        keep.append(buf)
        f.pixels, f.bpp, f.stride = buf, 2, w * 2
        f.timestamp = t0 + i * 1e3 / fps
        f.domain = rs.timestamp_domain.hardware_clock
        f.frame_number = i
        f.profile = prof.as_video_stream_profile()
        sensor.set_metadata(rs.frame_metadata_value.actual_exposure, int(exposure_us))
        sensor.on_video_frame(f)
        time.sleep(0.005)
    time.sleep(0.1)
    rsens.stop()
    rsens.close()
    del rsens, rec
    return path


# ---------------------------------------------------------------------------------------------- the fake

@dataclass
class _Frame:
    data: np.ndarray
    ts_ms: float
    number: int
    exposure: float | None
    domain: str = "hardware_clock"

    def get_depth_frame(self) -> _Frame:
        return self

    def get_data(self) -> np.ndarray:
        return self.data

    def get_frame_timestamp_domain(self) -> str:
        return self.domain

    def get_timestamp(self) -> float:
        return self.ts_ms

    def get_frame_number(self) -> int:
        return self.number

    def supports_frame_metadata(self, key: str) -> bool:
        return self.exposure is not None

    def get_frame_metadata(self, key: str) -> float:
        assert self.exposure is not None
        return self.exposure


@dataclass
class FakeDevice:
    width: int = 848
    height: int = 480
    fps: int = 30
    fx: float = 424.0
    fy: float = 424.0
    cx: float = 424.0
    cy: float = 240.0
    coeffs: tuple[float, ...] = (0.0,) * 5
    depth_scale: float = 0.001
    clock_offset_s: float = -1000.0
    """device clock = host clock + this (the device's own epoch)."""
    transport_s: float = 0.015
    queued: deque[_Frame] = field(default_factory=deque)
    n: int = 0
    has_clock: bool = True

    def device_now_ms(self) -> float:
        return (time.time() + self.clock_offset_s) * 1e3

    def push(self, img: np.ndarray, exposure: float | None = 8500.0) -> None:
        """A frame captured ``transport_s`` ago, waiting in the pipeline's queue."""
        self.queued.append(_Frame(img, self.device_now_ms() - 1e3 * self.transport_s, self.n, exposure))
        self.n += 1


class FakeRS:
    """Enough of pyrealsense2's surface for drivers/camera/realsense.py (see the module docstring)."""

    stream = SimpleNamespace(depth="depth")
    format = SimpleNamespace(z16="z16")
    timestamp_domain = SimpleNamespace(hardware_clock="hardware_clock", global_time="global_time",
                                       system_time="system_time")
    frame_metadata_value = SimpleNamespace(actual_exposure="actual_exposure")
    camera_info = SimpleNamespace(name="name", serial_number="serial_number")

    def __init__(self, device: FakeDevice) -> None:
        self.device = device
        self.started: list[tuple[Any, ...]] = []
        rs = self

        class config:  # noqa: N801 (pyrealsense2's name)
            def __init__(self) -> None:
                self.calls: list[tuple[Any, ...]] = []

            def enable_device(self, serial: str) -> None:
                self.calls.append(("device", serial))

            def enable_device_from_file(self, path: str, repeat_playback: bool = True) -> None:
                self.calls.append(("file", path))

            def enable_stream(self, *a: Any) -> None:
                self.calls.append(("stream", *a))

        class pipeline:  # noqa: N801
            def start(self, cfg: Any) -> Any:
                rs.started.append(tuple(cfg.calls))
                return _Profile(rs.device)

            def wait_for_frames(self, timeout_ms: int) -> _Frame:
                if not rs.device.queued:
                    raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
                return rs.device.queued.popleft()

            def poll_for_frames(self) -> _Frame | None:
                return rs.device.queued.popleft() if rs.device.queued else None

            def stop(self) -> None:
                pass

        self.config = config
        self.pipeline = pipeline


class _Profile:
    def __init__(self, dev: FakeDevice) -> None:
        self.dev = dev

    def get_device(self) -> Any:
        d = self.dev
        sensor = SimpleNamespace(get_depth_scale=lambda: d.depth_scale)
        out = SimpleNamespace(first_depth_sensor=lambda: sensor, supports=lambda k: True,
                              get_info=lambda k: {"name": "Fake D435", "serial_number": "42"}[k])
        if d.has_clock:
            out.get_device_time_ms = d.device_now_ms
        return out

    def get_stream(self, kind: str) -> Any:
        d = self.dev
        intr = SimpleNamespace(width=d.width, height=d.height, fx=d.fx, fy=d.fy, ppx=d.cx, ppy=d.cy,
                               model="distortion.brown_conrady", coeffs=list(d.coeffs))
        vsp = SimpleNamespace(get_intrinsics=lambda: intr, fps=lambda: d.fps)
        return SimpleNamespace(as_video_stream_profile=lambda: vsp)
