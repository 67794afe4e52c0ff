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


#: modules whose runs are the experiments' own traces (Table I, Fig. 9-12, lock-step demo and control runs):
#: every controller service they create must end without a bus-plausibility fault (issue 14: the physical
#: limits of controller/safety/bus_plausibility.py must never fire on physics the simulated arm can do)
_TRACE_MODULES = ("test_experiment_", "test_control_lockstep", "test_demo", "test_loop_cforce",
                  "test_service_cforce_damping", "test_plant_contact")


@pytest.fixture(scope="module", autouse=True)
def _no_false_bus_plausibility_faults(request: pytest.FixtureRequest) -> object:
    name = request.module.__name__.rsplit(".", 1)[-1]
    if not name.startswith(_TRACE_MODULES):
        yield None
        return
    from controller.service.service import ControllerService

    seen: list[ControllerService] = []
    orig = ControllerService.__init__

    def init(self: ControllerService, *a: object, **kw: object) -> None:
        orig(self, *a, **kw)  # type: ignore[arg-type]
        seen.append(self)

    mp = pytest.MonkeyPatch()
    mp.setattr(ControllerService, "__init__", init)
    try:
        yield seen
    finally:
        mp.undo()
    faults = [(dict(s.bus_check.faults), s.bus_check.peak_speed_radps) for s in seen if s.bus_check.faults]
    assert not faults, f"bus plausibility faulted on the experiments' own traces: {faults}"
