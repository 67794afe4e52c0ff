"""Suite-wide test policy.

Tests marked ``realtime`` run separate processes on wall-clock time (plant, controller, camera, probes) on a
2-core VM without PREEMPT_RT, where a host stall of tens of ms is a fact of life (docs/design.md#real-time-loop). Their
assertions stay strict; a failure is re-run up to twice (pytest-rerunfailures) and every re-run is shown
as ``R`` in the summary, so a test that fails three times in a row is a real failure.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

REALTIME_RERUNS = 2


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("realtime") is not None and item.get_closest_marker("flaky") is None:
            item.add_marker(pytest.mark.flaky(reruns=REALTIME_RERUNS, reruns_delay=1))


@pytest.fixture(scope="session", autouse=True)
def _cwd_in_a_temp_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Tests write only to temporary directories: anything written relative to the working directory (by a
    test, or by a process it starts without its own ``cwd``; the flight recorder's default ``dir`` is
    relative) lands in a session temp dir instead of the checkout, and the run files that demos and
    controllers announce themselves in (drivers/zenoh_announce.py) go to a session dir too, so a test never
    finds, or is found by, a demo running beside it."""
    old, old_run = os.getcwd(), os.environ.get("SOFTARM_RUN_DIR")
    d = tmp_path_factory.mktemp("cwd")
    os.environ["SOFTARM_RUN_DIR"] = str(tmp_path_factory.mktemp("run"))
    os.chdir(d)
    try:
        yield d
    finally:
        os.chdir(old)
        if old_run is None:
            os.environ.pop("SOFTARM_RUN_DIR", None)
        else:
            os.environ["SOFTARM_RUN_DIR"] = old_run
