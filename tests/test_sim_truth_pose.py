"""The camera's truth subscriber: a rendered frame carries the time its pose was true, not the render time."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from sim.demo.truth import TruthScene


class _Payload:
    def __init__(self, b: bytes) -> None:
        self._b = b

    def to_bytes(self) -> bytes:
        return self._b


class _Sample:
    def __init__(self, doc: dict[str, Any] | str) -> None:
        self.payload = _Payload((doc if isinstance(doc, str) else json.dumps(doc)).encode())


class _Session:
    def __init__(self) -> None:
        self.cb: Callable[[Any], None] | None = None

    def declare_subscriber(self, _key: str, cb: Callable[[Any], None]) -> Any:
        self.cb = cb
        return self

    def undeclare(self) -> None:
        pass


def test_pose_is_stamped_with_the_truth_documents_time() -> None:
    session = _Session()
    truth = TruthScene(session, "softarm", (0.0, 0.0, 0.0))
    q0, _scene, stamp0 = truth.pose()  # nothing received yet: the default pose, now
    assert np.allclose(q0, 0.0) and abs(stamp0 - time.time()) < 0.05
    assert session.cb is not None
    age = 0.08
    doc = {"t_mono": time.monotonic() - age, "q": [0.1, -0.2, 0.3],
           "bodies": [{"region": "hand", "kind": "circle", "pos": [0.4, 0.5], "angle": 0.0, "radius": 0.045,
                       "half_length": 0.0}]}
    session.cb(_Sample(doc))
    session.cb(_Sample("{not json"))  # a bad document is ignored, the last good one stays
    q, scene, stamp = truth.pose()
    assert q.tolist() == [0.1, -0.2, 0.3]
    assert len(scene.shapes()) == len(TruthScene(_Session(), "x", (0, 0, 0)).scene().shapes()) + 1
    assert time.time() - stamp == pytest.approx(age, abs=0.02)  # the pose's time, not this call's
    truth.close()
