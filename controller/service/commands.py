"""Operator commands over Zenoh: parsing and validation, with a reason for every refusal.

Keys ``softarm/<robot>/cmd/<op>`` with a JSON object payload (docs/telemetry.md):
``move {"q": [q1, q2, q3]}``, ``stiffness {"policy": "max"|"constant"|..., "pct": 68}``, ``stop {}``,
``reset {}``, ``resume {}`` (after a contact reaction), ``release {}`` (end the protective stop after vision
loss); any may carry ``"id"`` (echoed in the reply). Validation runs in the Zenoh callback thread (never in
the loop): known op, a JSON object, no unknown fields, finite numbers, joint targets inside the limits, and a
token-bucket rate limit. Accepted commands go to the loop through a queue.

Every input is bounded before it is parsed (docs/security.md, "Input bounds"): the payload's size is
checked on its length, it must be UTF-8, its bracket nesting is counted before ``json.loads``, and number
tokens longer than :data:`MAX_NUMBER_CHARS` or outside the float range are refused by the parser's own
hooks — so nothing a peer sends raises, and a refusal always has a reason and a counted :attr:`Rejection.kind`.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

FIELDS: dict[str, set[str]] = {
    "move": {"q", "id"},
    "stiffness": {"policy", "pct", "id"},
    "stop": {"id"},
    "reset": {"id"},
    "release": {"id"},
    "resume": {"id"},  # after a contact reaction: back to the interrupted target (controller/safety/layer.py)
}


MAX_PAYLOAD_BYTES = 1024  # the longest valid command is ~120 bytes; anything larger is refused unread
MAX_NESTING = 4  # a valid command nests 2 deep ({"q": [...]})
MAX_NUMBER_CHARS = 32  # a float64 needs at most ~25 characters; a 400-digit integer is refused as a token
MAX_ID_CHARS = 64
MAX_ID_INT = 2**53  # ids round-trip through JSON clients that hold numbers as doubles
MAX_OP_CHARS = 32
#: every :attr:`Rejection.kind`; the validator counts refusals by these (``CommandValidator.rejected_by``)
REJECT_KINDS = ("unknown_op", "too_large", "encoding", "nesting", "number", "json", "not_object", "id",
                "unknown_field", "rate_limit", "q", "policy", "pct", "internal")


class _Refuse(Exception):
    """Raised by the JSON parser hooks to stop a parse with a reason (never escapes this module)."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(reason)
        self.kind, self.reason = kind, reason


def _parse_int(tok: str) -> int:
    if len(tok) > MAX_NUMBER_CHARS:
        raise _Refuse("number", f"number with {len(tok)} digits: at most {MAX_NUMBER_CHARS} characters")
    return int(tok)


def _parse_float(tok: str) -> float:
    if len(tok) > MAX_NUMBER_CHARS:
        raise _Refuse("number", f"number of {len(tok)} characters: at most {MAX_NUMBER_CHARS}")
    x = float(tok)
    if not math.isfinite(x):
        raise _Refuse("number", f"number {tok[:MAX_NUMBER_CHARS]} is not finite (outside the float range)")
    return x


def _parse_constant(tok: str) -> float:
    raise _Refuse("number", f"{tok} is not a finite number")


_DECODER = json.JSONDecoder(parse_int=_parse_int, parse_float=_parse_float, parse_constant=_parse_constant)


def nesting_depth(text: str, limit: int) -> int:
    """The deepest bracket nesting of JSON ``text`` outside strings, counted up to ``limit + 1`` (then it stops)."""
    depth = deepest = 0
    in_str = esc = False
    for ch in text:
        if in_str:
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == '"':
                in_str = False
        elif ch == '"':
            in_str = True
        elif ch in "[{":
            depth += 1
            if depth > deepest:
                deepest = depth
                if deepest > limit:
                    break
        elif ch in "]}":
            depth -= 1
    return deepest


def bounded_json(payload: bytes | str | None, max_bytes: int = MAX_PAYLOAD_BYTES,
                 max_nesting: int = MAX_NESTING) -> tuple[Any, str, str]:
    """(document, "", "") or (None, kind, reason): size, encoding and nesting are checked before the parse,
    number tokens during it; never raises for any input."""
    if payload is None:
        return {}, "", ""
    n = len(payload.encode("utf-8", "surrogatepass")) if isinstance(payload, str) else len(payload)
    if n > max_bytes:
        return None, "too_large", f"payload of {n} bytes: at most {max_bytes}"
    if isinstance(payload, (bytes, bytearray, memoryview)):
        try:
            text = bytes(payload).decode("utf-8")
        except UnicodeDecodeError as exc:
            return None, "encoding", f"payload is not UTF-8 (byte {exc.start})"
    else:
        text = payload
    if not text.strip():
        return {}, "", ""
    if nesting_depth(text, max_nesting) > max_nesting:
        return None, "nesting", f"payload nests deeper than {max_nesting} levels"
    try:
        return _DECODER.decode(text), "", ""
    except _Refuse as r:
        return None, r.kind, r.reason
    except json.JSONDecodeError as exc:
        return None, "json", f"payload is not JSON ({exc.msg} at char {exc.pos})"
    except (ValueError, RecursionError, OverflowError) as exc:  # belt and braces: any parser limit is a refusal
        return None, "json", f"payload is not acceptable JSON ({type(exc).__name__})"


def short_op(op: str) -> str:
    """An op name fit to echo in a reply (a key's last chunk is the peer's choice: bounded here)."""
    return op if len(op) <= MAX_OP_CHARS else op[:MAX_OP_CHARS] + "..."


@dataclass(frozen=True)
class Command:
    op: str
    args: dict[str, Any] = field(default_factory=dict)
    id: str | int | None = None


@dataclass(frozen=True)
class Rejection:
    op: str
    reason: str
    id: str | int | None = None
    kind: str = "internal"
    """one of :data:`REJECT_KINDS`: what the refusal is counted as"""


class RateLimiter:
    """Token bucket: ``rate`` commands per second on average, bursts of up to ``burst``."""

    def __init__(self, rate: float, burst: int) -> None:
        self.rate, self.burst = rate, float(burst)
        self.tokens = float(burst)
        self.last: float | None = None

    def allow(self, now: float) -> bool:
        if self.last is not None:
            self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


def _finite(x: Any) -> bool:
    """A JSON number that is a finite float64 (a huge int is refused, not an OverflowError)."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    try:
        return math.isfinite(float(x))
    except OverflowError:
        return False


class CommandValidator:
    def __init__(self, joint_limits: np.ndarray | tuple[float, ...], policies: set[str],
                 rate_hz: float = 20.0, burst: int = 10) -> None:
        self.limits = np.asarray(joint_limits, dtype=float)
        self.policies = policies
        self.rate = RateLimiter(rate_hz, burst)
        self.accepted = 0
        self.rejected = 0
        self.rejected_by: Counter[str] = Counter()

    def validate(self, op: str, payload: bytes | str | None, now: float) -> Command | Rejection:
        """Never raises: an unexpected error in validation is itself a refusal (kind ``internal``)."""
        try:
            out = self._validate(op, payload, now)
        except Exception as exc:  # noqa: BLE001 - a bug here must answer the peer, not kill the callback
            out = Rejection(short_op(op), f"command could not be validated ({type(exc).__name__})", None, "internal")
        if isinstance(out, Rejection):
            self.count_rejection(out.kind)
        else:
            self.accepted += 1
        return out

    def validate_zbytes(self, op: str, payload: Any, now: float) -> Command | Rejection:
        """:meth:`validate` for a Zenoh payload (ZBytes or None) as a gateway receives it: the length is checked
        on the ZBytes before it is copied into Python (a 1 MB put costs nothing but its transport). Never
        raises: a payload that cannot be read is a refusal (kind ``internal``)."""
        try:
            n = len(payload) if payload is not None else 0
            if n > MAX_PAYLOAD_BYTES:
                self.count_rejection("too_large")
                return Rejection(op, f"payload of {n} bytes: at most {MAX_PAYLOAD_BYTES}", None, "too_large")
            return self.validate(op, payload.to_bytes() if payload is not None else b"", now)
        except Exception as exc:  # noqa: BLE001 - a bad command must never end the gateway
            self.count_rejection("internal")
            return Rejection(op, f"command could not be read ({type(exc).__name__})", None, "internal")

    def count_rejection(self, kind: str) -> None:
        self.rejected += 1
        self.rejected_by[kind] += 1

    def _validate(self, op: str, payload: bytes | str | None, now: float) -> Command | Rejection:
        if op not in FIELDS:
            return Rejection(short_op(op), f"unknown command {short_op(op)!r}; known: {', '.join(sorted(FIELDS))}",
                             None, "unknown_op")
        doc, kind, why = bounded_json(payload)
        if kind:
            return Rejection(op, why, None, kind)
        if not isinstance(doc, dict):
            return Rejection(op, "payload must be a JSON object", None, "not_object")
        cid = doc.get("id")
        if cid is not None and not (isinstance(cid, str) and len(cid) <= MAX_ID_CHARS) and not (
                isinstance(cid, int) and not isinstance(cid, bool) and abs(cid) <= MAX_ID_INT):
            return Rejection(op, f"id must be a string of at most {MAX_ID_CHARS} characters or an integer "
                                 f"within ±2^53", None, "id")
        unknown = sorted(set(doc) - FIELDS[op])
        if unknown:
            names = ", ".join(repr(u[:MAX_OP_CHARS]) for u in unknown[:4]) + (", ..." if len(unknown) > 4 else "")
            return Rejection(op, f"unknown field(s) {names}; allowed: {', '.join(sorted(FIELDS[op]))}", cid,
                             "unknown_field")
        if op in ("move", "stiffness") and not self.rate.allow(now):
            return Rejection(op, f"rate limit: at most {self.rate.rate:g} commands/s (burst {int(self.rate.burst)})",
                             cid, "rate_limit")
        if op == "move":
            q = doc.get("q")
            if not isinstance(q, list) or len(q) != len(self.limits):
                return Rejection(op, f"q must be a list of {len(self.limits)} numbers (rad)", cid, "q")
            if not all(_finite(x) for x in q):
                return Rejection(op, "q must hold finite numbers (rad)", cid, "q")
            qa = np.array([float(x) for x in q], dtype=float)
            bad = np.abs(qa) > self.limits
            if np.any(bad):
                j = int(np.argmax(bad))
                return Rejection(op, f"q[{j}] = {qa[j]:+.4f} rad is outside the joint limit ±{self.limits[j]:.3f}",
                                 cid, "q")
            return Command(op, {"q": qa}, cid)
        if op == "stiffness":
            policy = doc.get("policy")
            if not isinstance(policy, str) or policy not in self.policies:
                return Rejection(op, f"policy must be one of {', '.join(sorted(self.policies))}", cid, "policy")
            args: dict[str, Any] = {"policy": policy}
            if "pct" in doc:
                pct = doc["pct"]
                if not _finite(pct) or not 1.0 <= float(pct) <= 100.0:
                    return Rejection(op, "pct must be a finite number in [1, 100] (%)", cid, "pct")
                args["pct"] = float(pct)
            elif policy == "constant":
                return Rejection(op, "policy 'constant' needs pct", cid, "pct")
            return Command(op, args, cid)
        return Command(op, {}, cid)


def reply_payload(op: str, ok: bool, reason: str, cid: str | int | None, state: str) -> bytes:
    return json.dumps({"v": 1, "op": op, "id": cid, "ok": ok, "reason": reason, "state": state},
                      separators=(",", ":")).encode()
