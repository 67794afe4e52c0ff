"""The C-Force prepare wrapper all perception workers share: a raising prepare is logged and reported, never
raised into perception's thread."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from controller.perception.cobstacle import CObstacleSnapshot, run_prepare


def _snap() -> CObstacleSnapshot:
    axes = [np.linspace(-1.0, 1.0, 4) for _ in range(3)]
    return CObstacleSnapshot(np.zeros((4, 4, 4), bool), axes, 0.0, 1, None, None, {})


def test_a_prepare_that_raises_is_reported_not_raised(caplog: pytest.LogCaptureFixture) -> None:
    seen: list[CObstacleSnapshot] = []
    s = _snap()
    assert run_prepare(seen.append, s) and seen == [s]

    def boom(_: CObstacleSnapshot) -> None:
        raise RuntimeError("kernel exploded")

    with caplog.at_level(logging.ERROR):
        assert run_prepare(boom, s) is False
    assert "C-Force prepare failed" in caplog.text and "kernel exploded" in caplog.text
