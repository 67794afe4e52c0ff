"""Suite-wide test policy.

Tests marked ``realtime`` run separate processes on wall-clock time (plant, controller, camera, probes) on a
2-core VM without PREEMPT_RT, where a host stall of tens of ms is a fact of life (docs/design.md#real-time-loop). Their
assertions stay strict; a failure is re-run up to twice (pytest-rerunfailures) and every re-run is shown
as ``R`` in the summary, so a test that fails three times in a row is a real failure.
"""

from __future__ import annotations

import pytest

REALTIME_RERUNS = 2


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("realtime") is not None and item.get_closest_marker("flaky") is None:
            item.add_marker(pytest.mark.flaky(reruns=REALTIME_RERUNS, reruns_delay=1))
