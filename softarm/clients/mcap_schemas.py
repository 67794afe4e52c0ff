"""JSON Schemas of the telemetry payloads (docs/telemetry.md) as MCAP channel schemas, so Foxglove and
other MCAP tools know each topic's fields. One schema per key kind; :func:`schema_for` picks it."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

_NUM = {"type": "number"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_VEC = {"type": "array", "items": _NUM_OR_NULL, "minItems": 1}  # null: NaN in the payload (no reading yet)
_PCT = {"type": "object", "properties": {k: _NUM for k in ("p50", "p99", "p999", "max")}}


def _obj(title: str, props: dict[str, Any], required: list[str] | None = None,
         extra: bool = True) -> dict[str, Any]:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": props, "required": required or ["v"], "additionalProperties": extra}


STATE_VECTORS = ("q", "qd", "q_ref", "q_target", "tau_c", "f_r", "tau", "tau_achieved", "p_cmd_ag", "p_cmd_ant",
                 "p_meas_ag", "p_meas_ant", "pt", "stiffness_pct")

STATE_TYPED: dict[str, Any] = {
    "v": {"const": 1}, "seq": {"type": "integer"}, "t": _NUM, "cycle": {"type": "integer"},
    "state": {"type": "string", "enum": ["init", "waiting_for_boards", "ready", "running", "safe_stop", "fault"]},
    "reason": {"type": "string"},
    **{k: _VEC for k in STATE_VECTORS},
    "saturated": {"type": "integer"}, "policy": {"type": "string"}, "cforce": {"type": "string"},
    "cobstacle_age_s": _NUM_OR_NULL, "lateness_us": _NUM, "compute_us": _NUM, "overruns": {"type": "integer"},
}


def _infer(v: Any) -> dict[str, Any]:
    if isinstance(v, bool):
        return {"type": ["boolean", "null"]}
    if isinstance(v, (int, float)):
        return _NUM_OR_NULL
    if isinstance(v, str):
        return {"type": ["string", "null"]}
    if isinstance(v, list):
        return _VEC
    return {}  # null in the example: any type


def _state_fields_from_code() -> dict[str, Any]:
    """Fields of the payload the running code encodes, so a field added to StateSample shows up in the schema
    without an edit here (typed loosely; the hand-typed ones above win)."""
    try:
        import numpy as np

        from controller.service.telemetry import StateSample, encode_state

        kw: dict[str, Any] = {}
        for f in dataclasses.fields(StateSample):
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
                continue
            t = str(f.type)
            kw[f.name] = np.zeros(3) if "Array" in t else {"int": 0, "float": 0.0, "str": "", "bool": False}.get(t)
        doc = json.loads(encode_state(StateSample(**kw)))
    except Exception:  # noqa: BLE001 - a schema is a convenience; never stop a recording over it
        return {}
    return {k: _infer(v) for k, v in doc.items()}


STATE = _obj("softarm.telemetry.State", {**_state_fields_from_code(), **STATE_TYPED},
             required=["v", "seq", "t", "state", "q"])

LOOP = _obj("softarm.telemetry.Loop", {
    "v": {"const": 1}, "seq": {"type": "integer"}, "t": _NUM, "rate_hz": _NUM, "cycles": {"type": "integer"},
    "window": {"type": "integer"}, "lateness_us": _PCT, "compute_us": _PCT, "period_us": _PCT,
    "overruns": {"type": "integer"}, "missed_periods": {"type": "integer"}, "overruns_per_min": _NUM,
    "phases_us": {"type": "object", "additionalProperties": _PCT}, "off_cpu_us": _PCT,
    "phase_window": {"type": "integer"}, "preempted_us": _PCT, "blocked_us": _PCT, "wake_runqueue_us": _PCT,
    "worst_cycle": {"type": "object", "properties": {"cycle": {"type": "integer"}, "wall_us": _NUM,
                                                     "off_cpu_us": _NUM, "phases_us": {"type": "object"}}},
    "state": {"type": "string"}, "telemetry_dropped": {"type": "integer"}, "telemetry_published": {"type": "integer"},
    "bus_drops": {"type": "object"}, "commands_rejected": {"type": ["object", "integer"]},
    "commands_rejected_by": {"type": "object"},
    "gateway": {"type": "object", "properties": {"handled": {"type": "integer"}, "max_us": _NUM, "max_cpu_us": _NUM,
                                                 "errors": {"type": "integer"}, "pending": {"type": "integer"}}},
})

REPLY = _obj("softarm.cmd.Reply", {
    "v": {"const": 1}, "op": {"type": "string"}, "id": {"type": ["string", "integer", "null"]},
    "ok": {"type": "boolean"}, "reason": {"type": "string"}, "state": {"type": "string"},
})

COMMAND = _obj("softarm.cmd.Command", {
    "q": {"type": "array", "items": _NUM}, "policy": {"type": "string"}, "pct": _NUM,
    "id": {"type": ["string", "integer"]},
}, required=[])

ALIVE = _obj("softarm.Liveliness", {"key": {"type": "string"}, "alive": {"type": "boolean"}}, required=["alive"])

RAW = _obj("softarm.RawPayload", {
    "key": {"type": "string"}, "size": {"type": "integer"}, "base64": {"type": "string", "contentEncoding": "base64"},
    "why": {"type": "string"},
}, required=["key", "size", "base64"])

# Foxglove's well-known image schema, JSON encoding (bytes are base64): the depth panel shows it as is
RAW_IMAGE = {
    "title": "foxglove.RawImage", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "frame_id": {"type": "string"}, "width": {"type": "integer"}, "height": {"type": "integer"},
        "encoding": {"type": "string"}, "step": {"type": "integer"},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
}


def schema_for(key: str) -> dict[str, Any]:
    """The schema of a key under ``softarm/<robot>/`` (or the raw wrapper for anything unknown)."""
    parts = key.split("/")
    tail = "/".join(parts[2:]) if len(parts) > 2 else key
    if tail == "telemetry/state":
        return STATE
    if tail == "telemetry/loop":
        return LOOP
    if tail == "cmd/reply":
        return REPLY
    if tail.startswith("cmd/"):
        return COMMAND
    if tail == "alive":
        return ALIVE
    if tail.startswith("camera/") and tail.endswith("/depth"):
        return RAW_IMAGE
    return _obj("softarm.Json", {}, required=[])
