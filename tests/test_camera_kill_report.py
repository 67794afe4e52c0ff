"""Reporting the camera-kill experiments (issue 20): the suite's pairing and target check, the demo's summary
of what the fallback did. Synthetic rows / telemetry: the runs themselves are in the experiment tests."""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.demo.report import camera_kill_summary
from sim.experiments.suite import compare_kill, summarise, with_killed


def _row(seed: int, peak: float, killed_peak: float, reached: bool = True) -> dict[str, Any]:
    def m(p: float, r: bool) -> dict[str, Any]:
        return {"contact": p > 1.0, "peak_force_n": p, "impulse_ns": 0.1 * p, "within_iso": p < 280.0,
                "time_to_target_s": 1.5 if r else None, "held_s": 0.0 if r else 2.0}
    return {"seed": seed, "method": "md", "policy": "MAX", **m(peak, True), "camera_killed": m(killed_peak, reached)}


def test_pairs_are_compared_against_the_target() -> None:
    rows = [_row(1, 0.0, 0.0, False), _row(2, 50.0, 40.0), _row(3, 0.0, 30.0, False), _row(4, 10.0, 10.5)]
    speeds = {1: 0.3, 2: 1.2, 3: 0.45, 4: 0.8}
    k = compare_kill(rows, speeds)["md/MAX"]
    assert k["pairs"] == 4 and k["contacts_working"] == 2 and k["contacts_killed"] == 3
    assert [w["seed"] for w in k["worse"]] == [3]  # 10.5 vs 10 N is within the 1 N margin
    assert k["slow_pairs"] == 2 and [w["seed"] for w in k["slow_contacts"]] == [3]
    assert k["reached_killed"] == 2 and not k["target_met"]
    ok = compare_kill([_row(2, 50.0, 40.0)], speeds)["md/MAX"]
    assert ok["target_met"]
    s = summarise(with_killed(rows))
    assert set(s) == {"md/MAX", "md/MAX/camera-killed"}
    assert s["md/MAX/camera-killed"]["contacts"] == 3 and s["md/MAX"]["contacts"] == 2


def test_demo_summary_says_what_the_fallback_did() -> None:
    t = np.arange(0.0, 2.0, 0.1)
    st = []
    for ti in t:
        lost = ti >= 1.3
        st.append({"vision_stale": lost, "fallback": ("hold" if ti < 1.6 else "away") if lost else None,
                   "hold": "vision_lost" if lost and ti < 1.6 else None,
                   "fallback_growth_m": 0.2 if lost else None, "stiffness_pct": [50.0, 50.0, 50.0] if lost
                   else [100.0, 100.0, 100.0]})
    s = camera_kill_summary(st, t, 1.0)
    assert s["killed_at_s"] == 1.0 and s["vision_lost_at_s"] == 1.3 and s["detect_s"] == 0.3
    assert s["fallback_modes"] == ["away", "hold"] and s["hold_reasons"] == ["vision_lost"]
    assert s["max_growth_m"] == 0.2 and s["max_stiffness_pct_while_lost"] == 50.0
    none = camera_kill_summary(st[:5], t[:5], 1.0)
    assert none["vision_lost_at_s"] is None and none["fallback_modes"] == []
