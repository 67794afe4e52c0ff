from pathlib import Path

import pytest

from controller.config import Config, ConfigError, config_from_dict, load_config
from controller.config.schema import to_plain

ROOT = Path(__file__).resolve().parents[1]


def test_default_yaml_equals_embedded_defaults() -> None:
    assert to_plain(load_config(ROOT / "config" / "default.yaml")) == to_plain(Config())


@pytest.mark.parametrize(
    ("raw", "expected"),
    [
        ({"robot": {"links": [{"length_m": -1}] * 3}}, "robot.links[0].length_m = -1"),
        ({"bus": {"interface": "can9"}}, "bus.interface = 'can9': must be one of"),
        ({"loop": {"rate_hz": "fast"}}, "loop.rate_hz = 'fast'"),
        ({"loop": {"rate_hz": float("nan")}}, "finite"),
        ({"robot": {"joint_limit_rad": [1.0, 1.0]}}, "must be a list of 3 items"),
        ({"bux": {}}, "bux: unknown key"),
        ({"boards": {"valve": [{"node_id": 1, "joint": 0}, {"node_id": 1, "joint": 1},
                               {"node_id": 3, "joint": 2}]}}, "own node id"),
        ({"pressure": {"pt_max_bar": 9.0, "p_max_bar": 4.0}}, "pt_max_bar = 9.0"),
        ({"stiffness": {"min_pct": 90, "max_pct": 80}}, "min_pct = 90"),
    ],
)
def test_bad_values_name_field_value_and_rule(raw: dict, expected: str) -> None:
    with pytest.raises(ConfigError) as err:
        config_from_dict(raw)
    assert expected in str(err.value)


def test_bad_yaml_reports_line(tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("loop:\n  rate_hz: [1, 2\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: not valid YAML at line"):
        load_config(f)


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.yaml")


def test_partial_file_keeps_other_defaults(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("loop:\n  rate_hz: 1000\n")
    cfg = load_config(f)
    assert cfg.loop.rate_hz == 1000.0
    assert cfg.bus.bitrate == Config().bus.bitrate


@pytest.mark.parametrize("path", sorted((ROOT / "config" / "examples").glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_examples_pass_check_config(path: Path) -> None:
    from softarm.cli import main

    assert main(["check-config", str(path)]) == 0
