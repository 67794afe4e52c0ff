"""RealSense source: decimation and intrinsics, the device clock mapped to the host's, exposure/latency, the
configuration and cache checks, ``softarm camera --source realsense``.

Two kinds of test, labelled: ``real``: librealsense itself (pyrealsense2's software device writes a
recording, ``rs.pipeline`` plays it back: the path a connected camera's frames take), skipped with the
reason where pyrealsense2 cannot load; ``fake``: the driver against tests/realsense_helpers.FakeRS, a fake
of the pyrealsense2 calls it makes, for what a recording cannot show (a device clock to query, frames
queued behind the reader, lens distortion, a missing module)."""

from __future__ import annotations

import builtins
import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from realsense_helpers import FakeDevice, FakeRS, write_recording

from controller.config import dump_config, load_config
from controller.control.arm_model import ArmModel
from controller.perception.camera_model import PinholeCamera
from controller.perception.device_check import cache_mismatch, config_mismatches
from drivers.camera.realsense import ClockMapper, RealSenseSource, plan_decimation
from drivers.camera.sources import SourceError
from drivers.zenoh_session import free_tcp_port, open_session
from sim.scene.camera import SimDepthCamera
from sim.scene.shapes import preset

# an 848x480 device whose centred 640x480 crop decimated by 4 is exactly the default 160x120 camera
DEV = {"width": 848, "height": 480, "fx": 560.0, "fy": 560.0, "cx": 104 + 4 * 80 + 1.5, "cy": 4 * 60 + 1.5}
Q = np.array([0.3, -0.4, 0.5])


# ---------------------------------------------------------------------------------------------- pure logic

def test_decimation_keeps_the_nearest_valid_depth_and_maps_intrinsics() -> None:
    d = plan_decimation(848, 480, 160, 120)
    assert (d.k, d.x0, d.y0) == (4, 104, 0)
    rng = np.random.default_rng(0)
    raw = rng.integers(500, 3000, (480, 848)).astype(np.uint16)
    raw[rng.random(raw.shape) < 0.3] = 0
    raw[0:4, 104:108] = 0  # a fully invalid block stays invalid
    out = d.apply(raw)
    assert out.shape == (120, 160) and out[0, 0] == 0
    blk = raw[8:12, 104 + 20:104 + 24].astype(float)
    assert out[2, 5] == (blk[blk > 0].min() if (blk > 0).any() else 0)
    # a world point seen at device pixel (u, v) is seen at the decimated pixel the formula says
    fx, fy, cx, cy = d.intrinsics(DEV["fx"], DEV["fy"], DEV["cx"], DEV["cy"])
    assert (fx, fy, cx, cy) == (140.0, 140.0, 80.0, 60.0)
    for u, v in [(104 + 1.5, 1.5), (500.0, 300.0)]:
        x, y = (u - DEV["cx"]) / DEV["fx"], (v - DEV["cy"]) / DEV["fy"]
        assert np.isclose(fx * x + cx, (u - d.x0 - 1.5) / 4) and np.isclose(fy * y + cy, (v - d.y0 - 1.5) / 4)
    with pytest.raises(SourceError, match="smaller"):
        plan_decimation(424, 240, 640, 480)


def test_clock_mapper_min_delay_tracks_the_fastest_delivery() -> None:
    cm = ClockMapper(window_s=2.0)
    rng = np.random.default_rng(1)
    host0, dev0 = 1.7e9, 5000.0
    for i in range(200):
        dev = dev0 + i / 30
        arrival = host0 + i / 30 + 0.020 + rng.exponential(0.004)
        cap = cm.map(dev * 1e3, arrival)
        assert arrival - cap >= 0.0
    assert cm.source == "min-delay"
    assert abs(cm.offset_s - (host0 - dev0 + 0.020)) < 0.002
    cm.map(10.0, host0 + 10.0)  # device clock reset: resync instead of a 5000 s jump
    assert cm.resyncs == 1 and abs(cm.offset_s - (host0 + 10.0 - 0.010)) < 1e-6


# ---------------------------------------------------------------------------------------------- fake rs API

def test_fake_device_clock_query_gives_true_latency_and_drops_queued_frames() -> None:
    dev = FakeDevice(**{k: v for k, v in DEV.items()})
    rs = FakeRS(dev)
    src = RealSenseSource("42", (160, 120), (848, 480, 30), rs=rs)
    assert ("device", "42") in rs.started[0] and ("stream", "depth", 848, 480, "z16", 30) in rs.started[0]
    assert src.intrinsics.perception()["fx_px"] == 140.0
    img = np.full((480, 848), 1500, dtype=np.uint16)
    for _ in range(3):  # the reader fell behind: three frames queued
        t_push = time.time()
        dev.push(img)
    counts, info = src.read()
    waited_ms = 1e3 * (time.time() - t_push)
    assert counts.shape == (120, 160) and info.number == 2 and src.dropped == 2
    assert src.clock.source == "device-query"
    # the real 15 ms transport (plus the time the frame waited for us), not "0 above the fastest delivery"
    assert 1e3 * dev.transport_s - 2.0 <= info.latency_ms <= 1e3 * dev.transport_s + waited_ms + 2.0, info
    assert abs(info.capture_s - (t_push - dev.transport_s)) < 0.002
    assert info.exposure_us == 8500.0
    st = src.stats()
    assert st["clock_source"] == "device-query" and st["exposure_us"] == 8500.0 and st["dropped"] == 2
    with pytest.raises(SourceError, match="no frame"):
        src.read()


def test_fake_distorted_stream_and_missing_module_are_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(SourceError, match="distortion"):
        RealSenseSource("", (160, 120), (848, 480, 30), rs=FakeRS(FakeDevice(coeffs=(0.1, 0, 0, 0, 0))))
    real_import = builtins.__import__

    def no_rs(name: str, *a: Any, **kw: Any) -> Any:
        if name == "pyrealsense2":
            raise ImportError("No module named 'pyrealsense2'")
        return real_import(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", no_rs)
    monkeypatch.delitem(sys.modules, "pyrealsense2", raising=False)
    with pytest.raises(SourceError, match=r"pip install 'softarm\[realsense\]'"):
        RealSenseSource("", (160, 120), (848, 480, 30))


def test_config_and_cache_checks(tmp_path: Path) -> None:
    from controller.perception.precompute import build_index, cache_path, geometry_from_config, save_index

    cfg = load_config()
    cfg = replace(cfg, perception=replace(cfg.perception, grid=8, cache_dir=str(tmp_path)))
    d = plan_decimation(848, 480, 160, 120)
    fx, fy, cx, cy = d.intrinsics(DEV["fx"], DEV["fy"], DEV["cx"], DEV["cy"])
    dev = {"width": 160, "height": 120, "fx_px": fx, "fy_px": fy, "cx_px": cx, "cy_px": cy, "depth_unit_m": 0.001}
    assert config_mismatches(cfg.camera, dev) == []
    assert cache_mismatch(cfg, cfg.camera, dev) is None  # no cache yet: nothing to disagree with
    bad = {**dev, "fx_px": 141.2, "depth_unit_m": 0.0001}
    msgs = config_mismatches(cfg.camera, bad)
    assert any("fx_px" in m for m in msgs) and any("depth_unit_m" in m for m in msgs)
    # a cache built for other intrinsics is refused, one built for the device's is fine
    other = replace(cfg.camera, fx_px=150.0)
    save_index(build_index(*geometry_from_config(cfg, other)), cache_path(cfg))
    assert "precompute" in (cache_mismatch(cfg, cfg.camera, dev) or "")
    save_index(build_index(*geometry_from_config(cfg)), cache_path(cfg))
    assert cache_mismatch(cfg, cfg.camera, dev) is None


# ---------------------------------------------------------------------------------------------- real librealsense

def _device_frames(n: int, scene: str = "beside") -> list[np.ndarray]:
    cam = replace(load_config().camera, width=DEV["width"], height=DEV["height"], fx_px=DEV["fx"], fy_px=DEV["fy"],
                  cx_px=DEV["cx"], cy_px=DEV["cy"], invalid_fraction=0.0)
    sim = SimDepthCamera(cam, ArmModel.from_config(load_config().robot), preset(scene), seed=2)
    return [sim.render_counts(Q) for _ in range(n)]


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[np.ndarray]]:
    frames = _device_frames(4) * 10  # 40 frames, 1.3 s at 30 Hz
    path = tmp_path_factory.mktemp("rs") / "cell.db3"
    return write_recording(path, frames, fx=DEV["fx"], fy=DEV["fy"], cx=DEV["cx"], cy=DEV["cy"], depth_scale=0.001,
                           exposure_us=7800.0), frames


def test_real_pipeline_playback_gives_device_intrinsics_frames_and_timing(recording: Any) -> None:
    path, frames = recording
    src = RealSenseSource(str(path), (160, 120), (848, 480, 30))
    try:
        i = src.intrinsics
        assert (i.width, i.height, i.serial) == (848, 480, "000000000001")
        assert abs(i.depth_scale_m - 0.001) < 1e-9
        per = i.perception()
        assert [round(per[k], 6) for k in ("fx_px", "fy_px", "cx_px", "cy_px")] == [140.0, 140.0, 80.0, 60.0]
        got = []
        for _ in range(8):
            counts, info = src.read()
            got.append((counts, info, time.time()))
    finally:
        src.close()
    dec = [src.intrinsics.decimation.apply(f) for f in frames]
    for counts, info, arrival in got:  # real-time playback may skip a frame, so match by content
        assert any(np.array_equal(counts, d) for d in dec)
        assert info.exposure_us == 7800.0 and info.domain == "hardware_clock"
        # the recording's device clock (1000 s behind) mapped to this host's: captured just before arrival
        assert -1e-3 <= arrival - info.capture_s < 0.5 and info.latency_ms >= 0.0
    steps = np.diff([info.device_ms for _, info, _ in got]) * 30 / 1e3  # the recording's device clock came through
    assert np.allclose(steps, np.round(steps), atol=0.01) and (np.round(steps) >= 1).all(), steps
    # the decimated frame is what the configured 160x120 camera sees: the same arm pixels
    near = PinholeCamera.from_config(load_config().camera)
    sim = SimDepthCamera(load_config().camera, ArmModel.from_config(load_config().robot), preset("beside"))
    direct = sim.render_counts(Q, noise=False).astype(float)
    dec = got[0][0].astype(float)
    both = (direct > 0) & (dec > 0)
    assert both.mean() > 0.9 and np.median(np.abs(direct[both] - dec[both])) < 10  # mm
    assert near.width == 160


def _cfg_file(tmp_path: Path, **camera: Any) -> Path:
    cfg = load_config()
    raw = yaml.safe_load(dump_config(cfg))
    raw["camera"].update(camera, device_mode="848x480@30")
    raw["perception"].update(grid=8, cache_dir=str(tmp_path / "cache"))
    p = tmp_path / "cell.yaml"
    p.write_text(yaml.safe_dump(raw), encoding="utf-8")
    return p


def _camera(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "softarm", "camera", *args], capture_output=True, text=True,
                          timeout=120)


def test_real_camera_command_refuses_writes_and_publishes(recording: Any, tmp_path: Path) -> None:
    path, frames = recording
    cfg_file = _cfg_file(tmp_path, fx_px=150.0)
    p = _camera(["--config", str(cfg_file), "--source", f"realsense:{path}", "--frames", "2"])
    assert p.returncode == 2 and "camera.fx_px = 150" in p.stderr and "--write-intrinsics" in p.stderr, p.stderr
    p = _camera(["--config", str(cfg_file), "--source", f"realsense:{path}", "--write-intrinsics"])
    assert p.returncode == 0, p.stderr
    cam = load_config(cfg_file).camera
    assert (cam.fx_px, cam.cx_px, cam.cy_px) == (140.0, 80.0, 60.0) and (tmp_path / "cell.yaml.bak").exists()
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    s = open_session(listen=[ep], connect=[])
    got: list[bytes] = []
    info: list[dict[str, Any]] = []
    subs = [s.declare_subscriber("softarm/*/camera/cam0/depth", lambda x: got.append(x.payload.to_bytes())),
            s.declare_subscriber("softarm/*/camera/cam0/info", lambda x: info.append(json.loads(x.payload.to_bytes())))]
    try:
        time.sleep(0.3)
        p = _camera(["--config", str(cfg_file), "--source", f"realsense:{path}", "--loop", "--frames", "45",
                     "--connect", ep])
        assert p.returncode == 0, p.stderr
        time.sleep(0.3)
    finally:
        for sub in subs:
            sub.undeclare()
        s.close()
    from drivers.camera.wire import decode_frame

    frames_rx = [decode_frame(b)[0] for b in got]
    assert len(frames_rx) >= 40 and all(f is not None and f.counts.shape == (120, 160) for f in frames_rx)
    assert all(f is not None and abs(f.stamp - time.time()) < 30 for f in frames_rx)
    assert info and info[-1]["exposure_us"] == 7800.0 and info[-1]["decimation"] == 4
    assert '"latency_ms_p50"' in p.stderr
