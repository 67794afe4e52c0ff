"""Reading configuration files: YAML in, validated :class:`Config` out, one clear error otherwise."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import yaml

from controller.config.model import Config
from controller.config.perception import CameraConfig
from controller.config.schema import ConfigError, build, to_plain


def load_config(path: str | Path | None = None) -> Config:
    """The embedded defaults when ``path`` is None, else the file merged over nothing (missing keys default)."""
    if path is None:
        return Config()
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read configuration file ({exc.strerror})") from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ConfigError(f"{p}: not valid YAML{where}: {getattr(exc, 'problem', exc)}") from None
    try:
        return build(Config, _split_cameras(raw))
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None


def _split_cameras(raw: Any) -> Any:
    """``camera:`` as a list -> the first as ``camera``, the rest as ``extra_cameras`` (see Config.cameras)."""
    if not isinstance(raw, dict) or not isinstance(raw.get("camera"), list):
        return raw
    cams = raw["camera"]
    if not cams:
        raise ConfigError("camera: an empty list; give one camera mapping or a list of them")
    if "extra_cameras" in raw:
        raise ConfigError("camera: is a list, so extra_cameras must not be given as well")
    for i, c in enumerate(cams):
        build(CameraConfig, c, f"camera[{i}]")  # report problems under the name the file uses
    return {**raw, "camera": cams[0], "extra_cameras": cams[1:]}


def config_from_dict(raw: dict[str, Any] | None) -> Config:
    return build(Config, _split_cameras(raw or {}))


def plain_config(cfg: Config) -> dict[str, Any]:
    """The YAML form: ``camera:`` a list when there is more than one camera, no ``extra_cameras`` key."""
    out: dict[str, Any] = to_plain(cfg)
    extra = out.pop("extra_cameras", [])
    if extra:
        out["camera"] = [out["camera"], *extra]
    return out


def dump_config(cfg: Config) -> str:
    return yaml.safe_dump(plain_config(cfg), sort_keys=False)


def with_overrides(cfg: Config, **sections: Any) -> Config:
    """A copy of ``cfg`` with whole sections replaced (tests and experiments)."""
    return replace(cfg, **sections)
