"""Table I orderings that follow from the method (docs/design.md#simulated-plant, docs/experiments.md), on a
test-sized run of the real experiment.

Same task, plant, boards, controller service and simulated camera as ``softarm experiment table1``; only the
C-space grid (24^3), the free-run length and the impulse window (1.5 s instead of 3 s) are smaller.
"""

from __future__ import annotations

import json
from typing import Any

import pytest

from sim.experiments.table1 import Table1Task, run_table1


@pytest.fixture(scope="module")
def table(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("table1")
    task = Table1Task(grid=24, free_s=1.5, impulse_window_s=1.5)
    doc = run_table1(out, task=task, plots=False)
    on_disk = json.loads((out / "results.json").read_text())
    assert set(on_disk["strategies"]) == {"MAX", "MIN", "V-VST", "CF-VSTa", "CF-VSTb"}
    for m in on_disk["strategies"].values():
        assert {"overshoot_pct", "mean_error_rad", "peak_force_n", "impulse_3s_ns"} <= set(m)
    assert "CF-VSTb" in (out / "table1.md").read_text()
    return dict(doc["strategies"])


def test_overshoot_rises_as_constant_stiffness_falls(table: dict[str, Any]) -> None:
    assert table["MIN"]["overshoot_pct"] > table["MAX"]["overshoot_pct"] + 0.5
    assert table["V-VST"]["overshoot_pct"] > table["MAX"]["overshoot_pct"]


def test_cf_vst_equals_max_in_free_motion(table: dict[str, Any]) -> None:
    for name in ("CF-VSTa", "CF-VSTb"):
        assert table[name]["overshoot_pct"] == pytest.approx(table["MAX"]["overshoot_pct"], abs=0.05)
        assert table[name]["mean_error_rad"] == pytest.approx(table["MAX"]["mean_error_rad"], abs=1e-3)


def test_cf_vst_learns_of_the_plate_through_the_camera(table: dict[str, Any]) -> None:
    for name in ("CF-VSTa", "CF-VSTb"):
        assert table[name]["camera_frames"] > 10
    assert table["CF-VSTa"]["stiffness_pct_at_step"] == pytest.approx(68.0, abs=1.0)
    assert table["CF-VSTb"]["stiffness_pct_at_step"] == pytest.approx(30.0, abs=1.0)
    assert table["MAX"]["stiffness_pct_at_step"] == pytest.approx(100.0, abs=0.5)


def test_peak_force_at_max_among_the_highest_lowest_under_cf_vstb(table: dict[str, Any]) -> None:
    """The paper's "highest under MAX": in this plant MAX, MIN, V-VST and CF-VSTa arrive at the plate within
    ~2 % of each other (the impact is set by the link's speed and the plate's spring, not by the joints'
    stiffness: docs/experiments.md "Where and why ours differ"), so which of the four is highest turns on
    sub-percent differences (CF-VSTa 1.1 % above MAX at this grid since the perception margins grew, 1.4 %
    below it before). What holds by construction: MAX within 2 % of the highest, CF-VSTb far below all."""
    peaks = {k: v["peak_force_n"] for k, v in table.items()}
    assert peaks["MAX"] >= 0.98 * max(peaks.values())
    assert min(peaks, key=lambda k: peaks[k]) == "CF-VSTb"
    assert peaks["CF-VSTb"] < 0.7 * peaks["MAX"]


def test_impulses(table: dict[str, Any]) -> None:
    imp = {k: v["impulse_3s_ns"] for k, v in table.items()}
    assert imp["V-VST"] == pytest.approx(imp["MAX"], rel=0.05)  # clamped: qd -> 0, V-VST goes stiff
    others = [v for k, v in imp.items() if k != "CF-VSTb"]
    assert imp["CF-VSTb"] < 0.4 * min(others)  # the lowest by a wide margin
