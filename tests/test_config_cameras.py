"""``camera:`` as one mapping (as before) or as a list of cameras; the pose's roll key."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.config import ConfigError, config_from_dict, dump_config, load_config


def test_single_mapping_still_works() -> None:
    cfg = config_from_dict({"camera": {"name": "front", "width": 320, "height": 240}})
    assert cfg.camera.name == "front" and [c.name for c in cfg.cameras] == ["front"]
    assert cfg.camera_named(None) is cfg.camera and cfg.camera.roll_deg == 0.0


def test_a_list_of_cameras(tmp_path: Path) -> None:
    p = tmp_path / "two.yaml"
    p.write_text("camera:\n  - {name: front}\n  - {name: side, position_m: [1.5, 0.4, 0.6], look_at_m: [0, 0.35, 0],"
                 " roll_deg: 3.5}\n", encoding="utf-8")
    cfg = load_config(p)
    assert [c.name for c in cfg.cameras] == ["front", "side"]
    assert cfg.camera.name == "front" and cfg.camera_named("side").roll_deg == 3.5
    again = tmp_path / "again.yaml"
    again.write_text(dump_config(cfg), encoding="utf-8")
    assert "extra_cameras" not in again.read_text()
    assert load_config(again) == cfg


@pytest.mark.parametrize(("raw", "match"), [
    ({"camera": [{"name": "a"}, {"name": "a"}]}, "unique"),
    ({"camera": [{"name": "a"}, {"name": "b", "width": 3}]}, r"camera\[1\]\.width"),
    ({"camera": []}, "empty list"),
    ({"camera": [{"name": "a"}, 7]}, r"camera\[1\]"),
])
def test_bad_camera_lists_are_clear_errors(raw: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        config_from_dict(raw)


def test_unknown_camera_name() -> None:
    with pytest.raises(ConfigError, match="no camera named 'x'"):
        config_from_dict({}).camera_named("x")
