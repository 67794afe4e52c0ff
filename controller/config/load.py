"""Reading configuration files: YAML in, validated :class:`Config` out, one clear error otherwise."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import yaml

from controller.config.model import Config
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
        return build(Config, raw)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None


def config_from_dict(raw: dict[str, Any] | None) -> Config:
    return build(Config, raw or {})


def dump_config(cfg: Config) -> str:
    return yaml.safe_dump(to_plain(cfg), sort_keys=False)


def with_overrides(cfg: Config, **sections: Any) -> Config:
    """A copy of ``cfg`` with whole sections replaced (tests and experiments)."""
    return replace(cfg, **sections)
