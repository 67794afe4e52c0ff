"""Reading configuration files: YAML in, validated :class:`Config` out, one clear error otherwise."""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import yaml

from controller.config.model import Config
from controller.config.perception import CameraConfig
from controller.config.schema import ConfigError, build, to_plain

MAX_FILE_BYTES = 1 << 20  # a configuration is a few kB; a larger file is refused unread
MAX_NESTING = 16  # the schema nests at most 4 deep; a 3000-deep file is refused before it is composed
MAX_INDENT = 128  # columns of leading spaces/dashes (default.yaml uses at most 6)
MAX_ALIASES = 64  # YAML aliases the file may use (a billion-laughs file uses them to explode)
_ALIAS = re.compile(r"(?<![\w*])\*[^\s,\[\]{}]+")


def _check_shape(text: str) -> str:
    """Why ``text`` is refused before YAML parses it ('' if it is not): flow brackets nested deeper than
    :data:`MAX_NESTING`, a line indented (spaces and block-sequence dashes) past :data:`MAX_INDENT` columns,
    more than :data:`MAX_ALIASES` aliases. A cheap over-approximation on characters, so a refused file never
    reaches the recursive composer."""
    depth = deepest = 0
    for ch in text:
        if ch in "[{":
            depth += 1
            if depth > deepest:
                deepest = depth
        elif ch in "]}":
            depth = max(0, depth - 1)
    if deepest > MAX_NESTING:
        return f"nested more than {MAX_NESTING} levels deep"
    indent = max((len(line) - len(line.lstrip(" -")) for line in text.splitlines()), default=0)
    if indent > MAX_INDENT:
        return f"a line is indented {indent} columns (nesting); at most {MAX_INDENT}"
    if len(_ALIAS.findall(text)) > MAX_ALIASES:
        return f"more than {MAX_ALIASES} YAML aliases"
    return ""


def parse_config_text(data: bytes, where: str = "configuration") -> Any:
    """YAML bytes to plain data, with every failure a :class:`ConfigError` naming the problem (never a
    traceback): size, encoding (UTF-8 only; a UTF-16 or Latin-1 file is named as such), shape, YAML syntax,
    numbers PyYAML cannot build (an integer of more than 4300 digits), nesting past the parser's recursion."""
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError(f"{where}: {len(data)} bytes; a configuration file is at most {MAX_FILE_BYTES} bytes")
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise ConfigError(f"{where}: UTF-16 text; save the file as UTF-8")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ConfigError(f"{where}: not UTF-8 (byte 0x{data[exc.start]:02x} at offset {exc.start}, line {line}); "
                          "save the file as UTF-8") from None
    if "\x00" in text:
        raise ConfigError(f"{where}: contains NUL characters (UTF-16 or binary?); save the file as UTF-8 text")
    why = _check_shape(text)
    if why:
        raise ConfigError(f"{where}: {why}")
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ConfigError(f"{where}: not valid YAML{at}: {getattr(exc, 'problem', None) or exc}") from None
    except RecursionError:
        raise ConfigError(f"{where}: nested too deeply") from None
    except (ValueError, OverflowError) as exc:  # e.g. an integer with more digits than Python converts
        raise ConfigError(f"{where}: a value cannot be read ({type(exc).__name__}: {exc})") from None


def load_config(path: str | Path | None = None) -> Config:
    """The embedded defaults when ``path`` is None, else the file merged over nothing (missing keys default)."""
    if path is None:
        return Config()
    p = Path(path)
    try:
        with p.open("rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read configuration file ({exc.strerror})") from None
    raw = parse_config_text(data, str(p))
    try:
        return build(Config, _split_cameras(raw))
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{p}: nested too deeply") from None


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


def update_camera_keys(path: str | Path, name: str, **keys: Any) -> None:
    """Set ``keys`` of the camera called ``name`` in the YAML file at ``path`` (a single ``camera:`` mapping or
    one entry of the list). The result must load, else nothing is written; the old file is kept as
    ``FILE.bak``. YAML comments are not kept (a parsed-and-dumped file)."""
    p = Path(path)
    text = p.read_text(encoding="utf-8")
    raw = yaml.safe_load(text) or {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{p}: not a mapping")
    cams = raw.get("camera")
    if cams is None:
        cams = raw["camera"] = {}
    entries = cams if isinstance(cams, list) else [cams]
    target = next((c for c in entries if isinstance(c, dict) and c.get("name", "cam0") == name), None)
    if target is None:
        raise ConfigError(f"{p}: no camera named {name!r}")
    target.update({k: (list(v) if isinstance(v, tuple) else v) for k, v in keys.items()})
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
    try:
        load_config(tmp)
    except ConfigError:
        tmp.unlink()
        raise
    p.with_name(p.name + ".bak").write_text(text, encoding="utf-8")
    tmp.replace(p)


def with_keys(cfg: Config, values: Mapping[str, Any]) -> Config:
    """A copy of ``cfg`` with dotted keys set (``{"cforce.ks": 0.3}``), validated like a file: an unknown key
    or a value out of its range raises :class:`ConfigError` naming the key (parameter searches, overrides)."""
    if not values:
        return cfg
    raw = to_plain(cfg)
    for key, value in values.items():
        *head, leaf = key.split(".")
        node = raw
        for part in head:
            sub = node.get(part) if isinstance(node, dict) else None
            if not isinstance(sub, dict):
                raise ConfigError(f"{key}: unknown configuration key")
            node = sub
        if not head or leaf not in node:
            raise ConfigError(f"{key}: unknown configuration key")
        node[leaf] = list(value) if isinstance(value, tuple) else value
    return build(Config, raw)
