"""Does a depth device agree with the configuration (and with the precomputed arm depth index)?

A RealSense reports its own intrinsics and depth scale; the controller maps frames with the configured
ones, and its precomputed index was rendered with them. Any disagreement shifts the arm's rendered pixels
off the real ones (the self-filter leaves ghosts, eq. 2 compares the wrong rays), so the camera driver
refuses to publish until the configuration says what the device says (``softarm camera
--write-intrinsics`` writes it) and the index has been rebuilt (``softarm precompute``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

from controller.config import Config
from controller.config.perception import CameraConfig
from controller.perception.precompute import cache_key, cache_path, cached_key, geometry_from_config

PX_TOL = 0.05
"""Intrinsics closer than this (px) are the same camera (YAML keeps ~4 decimals)."""
UNIT_TOL = 0.005


def with_device(cam: CameraConfig, device: Mapping[str, float]) -> CameraConfig:
    """``cam`` with the device's image size, intrinsics and depth unit."""
    return replace(cam, width=int(device["width"]), height=int(device["height"]), fx_px=float(device["fx_px"]),
                   fy_px=float(device["fy_px"]), cx_px=float(device["cx_px"]), cy_px=float(device["cy_px"]),
                   depth_unit_m=float(device["depth_unit_m"]))


def config_mismatches(cam: CameraConfig, device: Mapping[str, float]) -> list[str]:
    """One line per key where the configuration differs from the device."""
    out = []
    for k in ("width", "height"):
        if int(getattr(cam, k)) != int(device[k]):
            out.append(f"camera.{k} = {getattr(cam, k)}, the device gives {int(device[k])}")
    for k in ("fx_px", "fy_px", "cx_px", "cy_px"):
        if abs(float(getattr(cam, k)) - float(device[k])) > PX_TOL:
            out.append(f"camera.{k} = {getattr(cam, k):g}, the device gives {float(device[k]):.4f}")
    if abs(cam.depth_unit_m - float(device["depth_unit_m"])) > UNIT_TOL * cam.depth_unit_m:
        out.append(f"camera.depth_unit_m = {cam.depth_unit_m:g}, the device's depth scale is "
                   f"{float(device['depth_unit_m']):g}")
    return out


def cache_mismatch(cfg: Config, cam: CameraConfig, device: Mapping[str, float]) -> str | None:
    """A message when a precomputed index for this camera exists but was built for other intrinsics."""
    dev_cam = with_device(cam, device)
    path = cache_path(cfg, dev_cam)
    have = cached_key(path)
    if have is None:
        return None
    want = cache_key(*geometry_from_config(cfg, dev_cam))
    if have == want:
        return None
    return (f"the precomputed arm depth index {path} was built for other camera intrinsics or pose than the "
            f"device's; rebuild it: softarm precompute --config <file> --force")
