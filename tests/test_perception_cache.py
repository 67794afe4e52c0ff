"""The arm depth cache: reused when valid, rebuilt with a message when stale or corrupt."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from perception_helpers import small_config

from controller.perception.precompute import cache_path, load_or_build


def test_cache_is_reused_then_stale_and_corrupt_files_are_rebuilt(tmp_path: Path) -> None:
    cfg = small_config(grid=8, width=48, cache_dir=str(tmp_path))
    said: list[str] = []
    first = load_or_build(cfg, say=said.append)
    path = cache_path(cfg)
    assert path.exists() and not said
    again = load_or_build(cfg, say=said.append)
    assert not said
    assert again.key == first.key
    for a, b in zip(first.links, again.links, strict=True):
        assert np.array_equal(a.efar, b.efar) and np.array_equal(a.gcfg, b.gcfg)

    # the same file name, other geometry: stale
    links = list(cfg.robot.links)
    links[2] = replace(links[2], length_m=0.18)
    stale_cfg = replace(cfg, robot=replace(cfg.robot, links=tuple(links)))
    assert cache_path(stale_cfg) == path
    rebuilt = load_or_build(stale_cfg, say=said.append)
    assert said and "stale" in said[-1]
    assert rebuilt.key != first.key

    # flipped bytes in the payload: corrupt (checksum), truncated: corrupt (unreadable)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    load_or_build(stale_cfg, say=said.append)
    assert "corrupt" in said[-1]
    path.write_bytes(path.read_bytes()[:1000])
    load_or_build(stale_cfg, say=said.append)
    assert "corrupt" in said[-1]
    n = len(said)
    load_or_build(stale_cfg, say=said.append)
    assert len(said) == n  # valid again after the rebuild


def test_precompute_command_builds_then_reuses(tmp_path: Path, capsys: object) -> None:
    import yaml

    from controller.config import dump_config
    from softarm.cli import main

    cfg = small_config(grid=8, width=48, cache_dir=str(tmp_path / "cache"))
    f = tmp_path / "c.yaml"
    f.write_text(yaml.safe_dump(yaml.safe_load(dump_config(cfg))))
    assert main(["precompute", "--config", str(f)]) == 0
    assert cache_path(cfg).exists()
    mtime = cache_path(cfg).stat().st_mtime_ns
    assert main(["precompute", "--config", str(f)]) == 0
    assert cache_path(cfg).stat().st_mtime_ns == mtime  # valid cache: not rebuilt
