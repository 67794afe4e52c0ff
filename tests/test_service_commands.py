"""Command validation: every refusal carries a reason."""

from __future__ import annotations

import numpy as np
import pytest

from controller.service.commands import Command, CommandValidator, Rejection


@pytest.fixture
def v() -> CommandValidator:
    return CommandValidator(np.ones(3), {"max", "constant"}, rate_hz=2.0, burst=3)


@pytest.mark.parametrize(("op", "payload", "needle"), [
    ("jump", b"{}", "unknown command"),
    ("move", b"not json", "not JSON"),
    ("move", b"[1, 2, 3]", "JSON object"),
    ("move", b'{"q": [0, 0]}', "list of 3"),
    ("move", b'{"q": [0, "a", 0]}', "finite"),
    ("move", b'{"q": [0, 1e999, 0]}', "finite"),
    ("move", b'{"q": [0, 0, 1.2]}', "q[2]"),
    ("move", b'{"q": [0, 0, 0], "speed": 3}', "unknown field"),
    ("stiffness", b'{"policy": "wobbly"}', "policy must be one of"),
    ("stiffness", b'{"policy": "constant"}', "needs pct"),
    ("stiffness", b'{"policy": "constant", "pct": 0}', "pct must be"),
    ("stop", b'{"now": true}', "unknown field"),
])
def test_bad_commands_refused_with_reason(v: CommandValidator, op: str, payload: bytes, needle: str) -> None:
    out = v.validate(op, payload, 0.0)
    assert isinstance(out, Rejection)
    assert needle in out.reason


def test_good_commands(v: CommandValidator) -> None:
    out = v.validate("move", b'{"q": [0.5, -0.2, 0.1], "id": "a1"}', 0.0)
    assert isinstance(out, Command) and out.id == "a1"
    assert np.allclose(out.args["q"], [0.5, -0.2, 0.1])
    out = v.validate("stiffness", b'{"policy": "constant", "pct": 68}', 0.0)
    assert isinstance(out, Command) and out.args == {"policy": "constant", "pct": 68.0}
    assert isinstance(v.validate("stop", b"", 0.0), Command)
    assert isinstance(v.validate("reset", None, 0.0), Command)


def test_rate_limit(v: CommandValidator) -> None:
    outs = [v.validate("move", b'{"q": [0, 0, 0]}', 0.0) for _ in range(5)]
    assert [isinstance(o, Command) for o in outs] == [True, True, True, False, False]
    assert "rate limit" in outs[-1].reason  # type: ignore[union-attr]
    assert isinstance(v.validate("move", b'{"q": [0, 0, 0]}', 1.0), Command)  # 2 tokens back after 1 s
    assert isinstance(v.validate("stop", b"", 1.0), Command)  # stop is never rate limited
