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


def test_the_slowest_cycle_is_kept_whole_with_its_phases() -> None:
    """Percentiles say that a cycle was slow; the worst cycle's own row says where (a fault's post-mortem)."""
    ph = CyclePhases(capacity=4)
    slow_at = 6
    for i in range(12):  # wraps the ring twice: the worst is kept even after its row is overwritten
        ph.begin()
        for k in range(len(PHASES)):
            if i == slow_at and k == PHASES.index("control"):
                t_end = time.perf_counter() + 0.004
                while time.perf_counter() < t_end:  # on the CPU: not off-CPU time
                    pass
            ph.mark(k)
        ph.end()
    w = ph.summary()["worst_cycle"]
    assert w["cycle"] == slow_at  # type: ignore[index]
    assert w["phases_us"]["control"] >= 3900  # type: ignore[index]
    assert w["wall_us"] >= w["phases_us"]["control"]  # type: ignore[index]
    assert max(w["phases_us"], key=w["phases_us"].get) == "control"  # type: ignore[index, arg-type]


def test_histograms_count_every_cycle_of_the_window_in_its_bin(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from controller.service.phases import HIST_EDGES_US
    from softarm.commands.bench_loop import plot_phase_histograms

    ph = CyclePhases(capacity=16)
    for i in range(20):
        ph.begin()
        for k in range(len(PHASES)):
            if k == PHASES.index("send") and i % 5 == 0:
                time.sleep(0.003)
            ph.mark(k)
        ph.end()
    h = ph.histograms()
    assert len(h["edges_us"]) == len(HIST_EDGES_US)  # type: ignore[arg-type]
    for name in (*PHASES, "off_cpu"):
        assert sum(h[name]) == 16, name  # type: ignore[arg-type]
    # the slow 'send' phases (3 ms) fall in bins at or above 3000 µs
    edges = HIST_EDGES_US
    slow = sum(c for c, lo in zip(h["send"], edges[:-1], strict=True) if lo >= 2000.0)  # type: ignore[arg-type]
    assert slow == sum(1 for i in range(4, 20) if i % 5 == 0)
    run = {"rate_hz": 1000.0, "cycles": 16, "final_state": "running", "subscriber": False, "perception_on": True,
           "phase_histograms": h}
    png = tmp_path / "loop.png"
    assert plot_phase_histograms([run], png) and png.stat().st_size > 5000
    assert not plot_phase_histograms([{"rate_hz": 1.0}], tmp_path / "none.png")


def test_off_cpu_time_is_split_into_preempted_and_blocked_where_linux_says() -> None:
    """A sleep inside a cycle is off-CPU but not runqueue time: it counts as blocked (what a GIL wait looks
    like), not as preempted."""
    import os

    if not os.path.exists("/proc/thread-self/schedstat"):
        import pytest

        pytest.skip("no /proc/thread-self/schedstat on this system")
    ph = CyclePhases(capacity=8)
    for _ in range(8):
        ph.begin()
        for k in range(len(PHASES)):
            if k == 1:
                time.sleep(0.003)
            ph.mark(k)
        ph.end()
    s = ph.summary()
    ph.close()
    assert s["blocked_us"]["p50"] >= 2500  # type: ignore[index]
    assert s["preempted_us"]["p50"] < s["blocked_us"]["p50"]  # type: ignore[index]
    assert "preempted" in ph.histograms() and s["worst_cycle"]["preempted_us"] is not None  # type: ignore[index]


def test_slow_cycles_are_counted_by_what_took_their_time() -> None:
    from controller.service.phases import PHASES, CyclePhases

    ph = CyclePhases(capacity=16)
    rows = [(0.0001, 0.0, 0.0), (0.0009, 0.0, 0.0), (0.0009, 0.0008, 0.0007), (0.0009, 0.0008, 0.0), (0.0002, 0.0, 0.0)]
    for wall_s, off, pre in rows:  # each cycle's wall time all in one phase: "control" for the first three
        ph.durations[ph.cycles, :] = 0.0
        ph.durations[ph.cycles, PHASES.index("control" if ph.cycles < 3 else "poll")] = wall_s
        ph.off_cpu[ph.cycles], ph.preempted[ph.cycles] = off, pre
        ph.cycles += 1
    sc = ph.slow_cycles(0.0005)
    assert sc == {"cycles": 3, "on_cpu_control": 1, "off_cpu_preempted": 1, "off_cpu_blocked": 1}
    assert ph.summary(0.001)["slow_cycles"] == sc



def test_histograms_reused_within_their_age_only_when_asked() -> None:
    from controller.service.phases import CyclePhases

    ph = CyclePhases(capacity=16)
    ph.durations[0, :] = 1e-4
    ph.cycles = 1
    first = ph.histograms()
    ph.durations[1, :] = 1e-2
    ph.cycles = 2
    assert ph.histograms(max_age_s=60.0) is first  # a status build within the minute: the same counts
    fresh = ph.histograms()
    assert fresh is not first and sum(fresh["sync"]) == 2  # type: ignore[arg-type]
