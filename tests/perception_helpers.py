"""Small configurations for perception tests: 16^3 grids and 80x60 images keep each test ~1 s."""

from __future__ import annotations

from dataclasses import replace

from controller.config import Config, load_config


def small_config(grid: int = 16, width: int = 80, cache_dir: str = "~/.cache/softarm-test",
                 **perception: float | str) -> Config:
    cfg = load_config()
    height = width * 3 // 4
    f = 140.0 * width / 160.0
    cam = replace(cfg.camera, width=width, height=height, fx_px=f, fy_px=f, cx_px=width / 2, cy_px=height / 2)
    per = replace(cfg.perception, grid=grid, cache_dir=cache_dir, **perception)
    return replace(cfg, camera=cam, perception=per)
