"""Drop-oldest queue and the payload schema."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.service.telemetry import SCHEMA_VERSION, DropOldestQueue, StateSample, decode, encode_state


def test_drop_oldest_keeps_the_newest_and_counts() -> None:
    q: DropOldestQueue[int] = DropOldestQueue(4)
    results = [q.put(i) for i in range(10)]
    assert results == [True] * 4 + [False] * 6
    assert q.dropped == 6 and q.put_count == 10
    assert q.drain() == [6, 7, 8, 9]
    assert q.pop() is None and len(q) == 0
    assert q.wait(0.0)  # the producer signalled


def _sample() -> StateSample:
    z = np.zeros(3)
    return StateSample(seq=7, t=1.5, cycle=750, state="running", reason="", q=np.array([0.1, 0.2, 0.3]),
                       qd=z, q_ref=z, q_target=z, tau_c=z, f_r=z, tau=z, tau_achieved=z, p_cmd_ag=z,
                       p_cmd_ant=z, p_meas_ag=z, p_meas_ant=z, pt=np.full(3, 5.0), stiffness_pct=np.full(3, 100.0),
                       saturated=0b010, policy="constant", cforce="none", cobstacle_age_s=math.nan,
                       lateness_us=3.0, compute_us=120.0, overruns=0)


def test_state_payload_roundtrip() -> None:
    doc = decode(encode_state(_sample()))
    assert doc["v"] == SCHEMA_VERSION and doc["seq"] == 7 and doc["state"] == "running"
    assert doc["q"] == [0.1, 0.2, 0.3] and doc["cobstacle_age_s"] is None and doc["saturated"] == 2
    s = _sample()
    s.p_meas_ag = np.array([np.nan, 1.0, np.inf])  # no reading yet: strict JSON null, never NaN
    raw = encode_state(s)
    assert b"NaN" not in raw and b"Infinity" not in raw
    assert decode(raw)["p_meas_ag"] == [None, 1.0, None]
    with pytest.raises(ValueError, match="schema version"):
        decode(b'{"v": 99}')
