"""The loop driver on a fake (simulated) clock: grid deadlines, skip-ahead on a stall, statistics."""

from __future__ import annotations

import numpy as np
import pytest

from controller.service.clock import SimClock
from controller.service.loop import FixedRateLoop, LoopStats, percentiles


def test_on_time_cycles_wake_on_the_grid() -> None:
    clock = SimClock()
    loop = FixedRateLoop(lambda now: clock.advance(0.0002), clock, 500.0)
    loop.wakes = []
    loop.run(max_cycles=10)
    assert np.allclose(np.diff(loop.wakes), 0.002)
    assert loop.stats.overruns == 0 and loop.stats.cycles == 10
    assert loop.stats.summary()["compute_us"]["p50"] == pytest.approx(200.0)  # type: ignore[index]


def test_stall_skips_ahead_without_a_burst() -> None:
    clock = SimClock()
    period = 0.002

    def body(now: float) -> None:
        if len(loop.wakes or []) == 5:
            clock.advance(3.5 * period)  # a 7 ms stall inside cycle 5

    loop = FixedRateLoop(body, clock, 1.0 / period)
    loop.wakes = []
    loop.run(max_cycles=10)
    wakes = np.array(loop.wakes)
    gaps = np.diff(wakes) / period
    # cycle 5 started at 5 periods, ended at 8.5; deadlines 6, 7, 8 are skipped, the next wake is 9
    assert gaps[4] == pytest.approx(4.0)
    assert np.all(gaps >= 1.0 - 1e-9), "no catch-up burst: never two cycles closer than a period"
    assert np.allclose(np.round(wakes / period), wakes / period), "still on the absolute grid"
    assert loop.stats.overruns == 1
    assert loop.stats.missed_periods == 3
    assert loop.stats.consecutive_overruns == 0  # later cycles were on time again


def test_consecutive_overruns_counted() -> None:
    clock = SimClock()
    loop = FixedRateLoop(lambda now: clock.advance(0.0025), clock, 500.0)
    loop.run(max_cycles=6)
    assert loop.stats.overruns == 6
    assert loop.stats.consecutive_overruns == 6


def test_ring_buffer_wraps_and_percentiles() -> None:
    st = LoopStats(1000.0, capacity=8)
    for i in range(20):
        st.record(i * 0.001, lateness=i * 1e-6, compute=1e-5)
    s = st.summary()
    assert s["window"] == 8 and s["cycles"] == 20
    assert s["lateness_us"]["max"] == pytest.approx(19.0)  # type: ignore[index]
    p = percentiles(np.arange(1001, dtype=float))
    assert p.p50 == 500.0 and p.p999 == pytest.approx(999.0) and p.max == 1000.0


def test_percentiles_equal_numpys_to_the_bit() -> None:
    """One sort instead of np.percentile's selection: the same numbers (linear interpolation), NaN in -> NaN."""
    rng = np.random.default_rng(7)
    for n in [*range(1, 40), 999, 1000, 1001, 4097, 65536]:
        x = rng.random(n) * 10.0 ** float(rng.integers(-7, 2))
        p = percentiles(x)
        ref = np.percentile(x, [50.0, 99.0, 99.9])
        assert (p.p50, p.p99, p.p999, p.max) == (ref[0], ref[1], ref[2], x.max())
    x = rng.random(100)
    x[17] = np.nan
    assert all(np.isnan(v) for v in (percentiles(x).p50, percentiles(x).max))
    col = rng.random((50, 3))[:, 1]  # a strided column, as the phase summary passes
    assert percentiles(col).p99 == np.percentile(col, 99.0)
