"""Operator commands over Zenoh: parsing and validation, with a reason for every refusal.

Keys ``softarm/<robot>/cmd/<op>`` with a JSON object payload (docs/telemetry.md):
``move {"q": [q1, q2, q3]}``, ``stiffness {"policy": "max"|"constant"|..., "pct": 68}``, ``stop {}``,
``reset {}``; any may carry ``"id"`` (echoed in the reply). Validation runs in the Zenoh callback thread
(never in the loop): known op, a JSON object, no unknown fields, finite numbers, joint targets inside the
limits, and a token-bucket rate limit. Accepted commands go to the loop through a queue.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

FIELDS: dict[str, set[str]] = {
    "move": {"q", "id"},
    "stiffness": {"policy", "pct", "id"},
    "stop": {"id"},
    "reset": {"id"},
}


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
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(float(x))


class CommandValidator:
    def __init__(self, joint_limits: np.ndarray | tuple[float, ...], policies: set[str],
                 rate_hz: float = 20.0, burst: int = 10) -> None:
        self.limits = np.asarray(joint_limits, dtype=float)
        self.policies = policies
        self.rate = RateLimiter(rate_hz, burst)
        self.accepted = 0
        self.rejected = 0

    def validate(self, op: str, payload: bytes | str | None, now: float) -> Command | Rejection:
        out = self._validate(op, payload, now)
        if isinstance(out, Rejection):
            self.rejected += 1
        else:
            self.accepted += 1
        return out

    def _validate(self, op: str, payload: bytes | str | None, now: float) -> Command | Rejection:
        if op not in FIELDS:
            return Rejection(op, f"unknown command {op!r}; known: {', '.join(sorted(FIELDS))}")
        raw = payload.decode("utf-8", "replace") if isinstance(payload, bytes) else (payload or "")
        try:
            doc = json.loads(raw) if raw.strip() else {}
        except json.JSONDecodeError as exc:
            return Rejection(op, f"payload is not JSON ({exc.msg} at char {exc.pos})")
        if not isinstance(doc, dict):
            return Rejection(op, "payload must be a JSON object")
        cid = doc.get("id")
        if cid is not None and not isinstance(cid, (str, int)):
            return Rejection(op, "id must be a string or an integer")
        unknown = sorted(set(doc) - FIELDS[op])
        if unknown:
            return Rejection(op, f"unknown field(s) {', '.join(unknown)}; allowed: {', '.join(sorted(FIELDS[op]))}",
                             cid)
        if op in ("move", "stiffness") and not self.rate.allow(now):
            return Rejection(op, f"rate limit: at most {self.rate.rate:g} commands/s (burst {int(self.rate.burst)})",
                             cid)
        if op == "move":
            q = doc.get("q")
            if not isinstance(q, list) or len(q) != len(self.limits):
                return Rejection(op, f"q must be a list of {len(self.limits)} numbers (rad)", cid)
            if not all(_finite(x) for x in q):
                return Rejection(op, "q must hold finite numbers (rad)", cid)
            qa = np.array(q, dtype=float)
            bad = np.abs(qa) > self.limits
            if np.any(bad):
                j = int(np.argmax(bad))
                return Rejection(op, f"q[{j}] = {qa[j]:+.4f} rad is outside the joint limit ±{self.limits[j]:.3f}",
                                 cid)
            return Command(op, {"q": qa}, cid)
        if op == "stiffness":
            policy = doc.get("policy")
            if not isinstance(policy, str) or policy not in self.policies:
                return Rejection(op, f"policy must be one of {', '.join(sorted(self.policies))}", cid)
            args: dict[str, Any] = {"policy": policy}
            if "pct" in doc:
                pct = doc["pct"]
                if not _finite(pct) or not 1.0 <= float(pct) <= 100.0:
                    return Rejection(op, "pct must be a finite number in [1, 100] (%)", cid)
                args["pct"] = float(pct)
            elif policy == "constant":
                return Rejection(op, "policy 'constant' needs pct", cid)
            return Command(op, args, cid)
        return Command(op, {}, cid)


def reply_payload(op: str, ok: bool, reason: str, cid: str | int | None, state: str) -> bytes:
    return json.dumps({"v": 1, "op": op, "id": cid, "ok": ok, "reason": reason, "state": state},
                      separators=(",", ":")).encode()
