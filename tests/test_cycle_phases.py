"""Where a cycle's time goes: every cycle's phases are recorded, add up to the cycle, and reach the loop's
statistics (status, telemetry/loop, softarm bench loop)."""

from __future__ import annotations

import time

import numpy as np

from controller.config import load_config
from controller.service.phases import PHASES, CyclePhases
from sim.runners.lockstep import LockstepRunner


def test_marks_split_the_cycle_and_off_cpu_is_wall_minus_cpu() -> None:
    ph = CyclePhases(capacity=8)
    for _ in range(10):  # wraps the ring
        ph.begin()
        for k in range(len(PHASES)):
            if k == 2:
                time.sleep(0.002)  # off the CPU: counted as off-CPU time, inside the 'supervise' phase
            ph.mark(k)
        ph.end()
    d = ph.durations
    assert ph.cycles == 10 and (d >= 0).all()
    assert (d[:, 2] >= 0.0019).all() and (ph.off_cpu >= 0.0015).all()
    s = ph.summary()
    assert set(s["phases_us"]) == set(PHASES) and s["phase_window"] == 8  # type: ignore[arg-type]
    assert s["phases_us"]["supervise"]["p50"] >= 1900  # type: ignore[index]


def test_service_cycles_report_their_phases() -> None:
    r = LockstepRunner(load_config(), record_s=1.0)
    try:
        r.start()
        r.service.move_to((0.3, 0.2, 0.1))
        r.run(0.5)
        svc = r.service
        n = min(svc.phases.cycles, svc.phases.capacity)
        assert n >= 200
        rows = svc.phases.durations[:n]
        assert (rows >= 0).all() and (rows[:, PHASES.index("control")] > 0).mean() > 0.5
        summary = svc.stats.summary()
        assert set(summary["phases_us"]) == set(PHASES)  # type: ignore[arg-type]
        assert np.isfinite(summary["off_cpu_us"]["p50"])  # type: ignore[index]
        assert svc.status()["loop"]["phases_us"]["poll"]["p50"] > 0
    finally:
        r.close()
