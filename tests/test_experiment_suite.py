"""The scenario suite: seeded approaches, deterministic results, summary per method x policy."""

from __future__ import annotations

from pathlib import Path

from controller.config import load_config
from controller.control.arm_model import ArmModel
from sim.experiments.suite import SPEED_RANGE, draw_scenario, run_suite


def test_draw_scenario_is_seeded_and_varied() -> None:
    arm = ArmModel.from_config(load_config().robot)
    a, b = draw_scenario(7, arm), draw_scenario(7, arm)
    assert a == b
    drawn = [draw_scenario(s, arm) for s in range(40)]
    assert len({d.hand_to for d in drawn}) == 40
    assert {d.region for d in drawn} == {"hand", "forearm"}
    assert all(SPEED_RANGE[0] <= d.speed_mps <= SPEED_RANGE[1] for d in drawn)
    assert all(d.hand_from[1] >= 0.0 for d in drawn)  # never starts inside the table


def test_suite_is_deterministic_and_summarised(tmp_path: Path) -> None:
    kw = {"methods": ["md"], "policies": ["CF-VST"], "grid": 24, "workers": 1}
    a = run_suite(tmp_path / "a", 1, first_seed=3, **kw)  # type: ignore[arg-type]
    b = run_suite(tmp_path / "b", 1, first_seed=3, **kw)  # type: ignore[arg-type]
    assert a["runs"] == b["runs"]
    s = a["summary"]["md/CF-VST"]
    assert s["runs"] == 1
    assert set(s) >= {"share_no_contact", "peak_force_n_mean_in_contact", "impulse_ns_mean_in_contact",
                      "share_within_iso", "time_to_target_s_median"}
    assert "md/CF-VST" in (tmp_path / "a" / "summary.md").read_text()
