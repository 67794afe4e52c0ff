"""Typed, validated construction of frozen dataclasses from YAML mappings.

Every config section is a frozen dataclass whose fields carry their limits in ``field(metadata=...)``
(see :func:`spec`). :func:`build` turns a parsed YAML mapping into that dataclass and reports the first
problem as one :class:`ConfigError` naming the dotted field path, the offending value and what is
allowed, so an operator never sees a traceback for a typo.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

T = TypeVar("T")


MAX_MESSAGE_CHARS = 400  # a ConfigError's message never exceeds this (a billion-laughs value is not printed whole)
MAX_VALUE_CHARS = 80  # a value quoted in a message is cut to this


class ConfigError(ValueError):
    """A configuration value is missing, mistyped or out of range; the message says which and why, in at most
    :data:`MAX_MESSAGE_CHARS` characters."""

    def __init__(self, message: str) -> None:
        super().__init__(bounded(message, MAX_MESSAGE_CHARS))


def bounded(text: str, limit: int) -> str:
    """``text`` cut to ``limit`` characters with a note of how much was cut."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text) - limit} more characters)"


def show(value: Any) -> str:
    """``repr(value)`` for a message, never longer than :data:`MAX_VALUE_CHARS` and never expanding a huge or
    deeply nested value in full (reprlib stops at a few levels and items)."""
    import reprlib

    r = reprlib.Repr()
    r.maxlevel, r.maxlist, r.maxtuple, r.maxdict, r.maxstring, r.maxother, r.maxlong = 3, 6, 6, 6, 60, 60, 40
    try:
        text = r.repr(value)
    except Exception:  # noqa: BLE001 - a repr that fails still gets a message
        text = f"<{type(value).__name__}>"
    return bounded(text, MAX_VALUE_CHARS)


def spec(
    default: Any = dataclasses.MISSING,
    *,
    lo: float | None = None,
    hi: float | None = None,
    choices: Sequence[Any] | None = None,
    unit: str = "",
    doc: str = "",
    length: int | None = None,
) -> Any:
    """A dataclass field with validation limits; lists/tuples are checked element-wise."""
    meta = {"lo": lo, "hi": hi, "choices": tuple(choices) if choices is not None else None,
            "unit": unit, "doc": doc, "length": length}
    if isinstance(default, (list, dict, set)):
        frozen = tuple(default) if isinstance(default, list) else default
        return dataclasses.field(default_factory=lambda: frozen, metadata=meta)
    if dataclasses.is_dataclass(default) and not isinstance(default, type):
        return dataclasses.field(default_factory=lambda: default, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _describe_limits(meta: Mapping[str, Any]) -> str:
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    if meta.get("choices") is not None:
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and hi is not None:
        return f"a number in [{lo}, {hi}]{unit}"
    if lo is not None:
        return f"a number >= {lo}{unit}"
    if hi is not None:
        return f"a number <= {hi}{unit}"
    return "a valid value"


def _check_scalar(path: str, value: Any, tp: Any, meta: Mapping[str, Any]) -> Any:
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path} = {show(value)}: must be true or false")
        return value
    if tp is float or tp is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path} = {show(value)}: must be {_describe_limits(meta)}")
        try:
            as_float = float(value)
        except OverflowError:  # an integer beyond the float range (a 400-digit number)
            raise ConfigError(f"{path} = {show(value)}: must be {_describe_limits(meta)}") from None
        if tp is int and not as_float.is_integer():
            raise ConfigError(f"{path} = {show(value)}: must be an integer")
        out: float | int = int(value) if tp is int else as_float
        if not math.isfinite(out):
            raise ConfigError(f"{path} = {show(value)}: must be a finite number")
        lo, hi = meta.get("lo"), meta.get("hi")
        if (lo is not None and out < lo) or (hi is not None and out > hi):
            raise ConfigError(f"{path} = {show(value)}: must be {_describe_limits(meta)}")
        if meta.get("choices") is not None and out not in meta["choices"]:
            raise ConfigError(f"{path} = {show(value)}: must be {_describe_limits(meta)}")
        return out
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path} = {show(value)}: must be a string")
        if meta.get("choices") is not None and value not in meta["choices"]:
            raise ConfigError(f"{path} = {show(value)}: must be {_describe_limits(meta)}")
        return value
    raise ConfigError(f"{path}: unsupported field type {tp!r} (programming error)")


def _convert(path: str, value: Any, tp: Any, meta: Mapping[str, Any]) -> Any:
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        members = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            if type(None) in get_args(tp):
                return None
            raise ConfigError(f"{path}: a value is required")
        return _convert(path, value, members[0], meta)
    if origin is typing.Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise ConfigError(f"{path} = {show(value)}: must be one of " + ", ".join(repr(a) for a in allowed))
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path} = {show(value)}: must be a list")
        if len(args) == 2 and args[1] is Ellipsis:
            want = meta.get("length")
            if want is not None and len(value) != want:
                raise ConfigError(f"{path} = {show(value)}: must be a list of {want} items")
            return tuple(_convert(f"{path}[{i}]", v, args[0], meta) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{path} = {show(value)}: must be a list of {len(args)} items")
        return tuple(_convert(f"{path}[{i}]", v, a, meta) for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return build(tp, value, path)
    return _check_scalar(path, value, tp, meta)


def build(cls: type[T], raw: Any, path: str = "") -> T:
    """Construct dataclass ``cls`` from ``raw`` (a mapping); missing keys take the field defaults."""
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{path or 'configuration'}: must be a mapping of keys to values, got {show(raw)}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = [k for k in raw if k not in fields]
    if unknown:
        key = unknown[0] if isinstance(unknown[0], str) else show(unknown[0])
        where = f"{path}.{key}" if path else key
        raise ConfigError(f"{bounded(where, MAX_VALUE_CHARS)}: unknown key; allowed keys here: "
                          f"{', '.join(sorted(fields))}")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        sub = f"{path}.{name}" if path else name
        if name in raw:
            kwargs[name] = _convert(sub, raw[name], hints[name], f.metadata)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{sub}: required key is missing")
    try:
        obj = cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{path + ': ' if path else ''}{exc}") from None
    check = getattr(obj, "validate", None)
    if callable(check):
        try:
            check()
        except ConfigError as exc:
            raise ConfigError(f"{path + ': ' if path else ''}{exc}") from None
    return obj


def to_plain(obj: Any) -> Any:
    """The inverse of :func:`build`: dataclasses and tuples to dicts and lists (for YAML/JSON dumps)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    return obj
