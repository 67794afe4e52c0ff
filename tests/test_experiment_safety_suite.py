"""The suite per safety variant: variant switches as params, per-speed-bin comparison, targets, plot."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from sim.experiments.safety_suite import compare, markdown, plot_bins, quasi_static_over, variant_params


def _row(seed: int, contact: bool, ttt: float | None, qs: float = 0.0, within: bool = True,
         delay: float | None = None) -> dict[str, Any]:
    iso = {"forearm": {"quasi_static_peak_n": qs, "transient_peak_n": 50.0}} if contact else {}
    return {"seed": seed, "contact": contact, "time_to_target_s": ttt, "within_iso": within, "iso": iso,
            "peak_force_n": 100.0 if contact else 0.0, "detection_delay_s": delay, "detections_without_touch": 0}


def test_variant_params_sets_every_switch_and_refuses_unknown() -> None:
    assert variant_params("paper") == {}
    p = variant_params("ssm", {"control.cforce_damping": 3.0})
    assert p == {"control.cforce_damping": 3.0, "safety.contact_detection": False, "safety.ssm": True,
                 "safety.pfl": True, "safety.preemptive_stiffness": True}
    with pytest.raises(ValueError, match="safety variant"):
        variant_params("everything")


def test_evade_variant_is_all_with_the_evasion_and_the_others_leave_it_off() -> None:
    from dataclasses import replace

    from controller.config import Config
    from sim.experiments.hand_scenario import safety_config

    assert variant_params("evade") == {**variant_params("all"), "safety.ssm_evade": True}
    cfg = Config()
    on = safety_config(replace(cfg, safety=replace(cfg.safety, ssm_evade=True)), "all")
    assert not on.safety.ssm_evade and on.safety.ssm  # a variant that does not name it switches it off
    assert safety_config(Config(), "evade").safety.ssm_evade


def test_yield_variant_is_detect_with_the_yield_and_the_others_leave_it_off() -> None:
    from dataclasses import replace

    from controller.config import Config
    from sim.experiments.hand_scenario import safety_config

    assert variant_params("yield") == {**variant_params("detect"), "safety.yield_to_bodies": True}
    cfg = Config()
    on = safety_config(replace(cfg, safety=replace(cfg.safety, yield_to_bodies=True)), "detect")
    assert not on.safety.yield_to_bodies and on.safety.contact_detection
    y = safety_config(Config(), "yield").safety
    assert y.yield_to_bodies and y.contact_detection and not (y.ssm or y.pfl or y.ssm_evade)


def test_compare_bins_and_targets(tmp_path: Path) -> None:
    scen = [{"seed": s, "speed_mps": v} for s, v in enumerate([0.3, 0.4, 0.7, 0.8, 0.9, 1.5])]
    paper = {"scenarios": scen, "runs": [_row(0, True, None, qs=200.0, within=False), _row(1, False, 2.0),
                                         _row(2, True, 3.0), _row(3, False, 2.0), _row(4, False, 2.0),
                                         _row(5, True, None, within=False)]}
    safe = {"scenarios": scen, "runs": [_row(0, False, 2.5), _row(1, False, 2.5), _row(2, False, 2.5),
                                        _row(3, False, 2.5), _row(4, False, 2.5),
                                        _row(5, True, 3.0, delay=0.004)]}
    comp = compare({"paper": paper, "all": safe})
    p, a = comp["paper"], comp["all"]
    assert [b["contacts"] for b in p["by_speed"].values()] == [1, 1, 1]
    assert [b["runs"] for b in p["by_speed"].values()] == [2, 3, 1]
    assert p["quasi_static_over_limit"] == [{"seed": 0, "regions": ["forearm"]}]
    assert not p["targets"]["slow_no_contact"]["met"] and a["targets"]["slow_no_contact"]["met"]
    assert not p["targets"]["no_quasi_static_over_limit"]["met"] and a["targets"]["no_quasi_static_over_limit"]["met"]
    assert a["targets"]["medium_contact_share"]["value"] == 0.0
    assert a["share_reached"] == 1.0 and p["share_reached"] == pytest.approx(4 / 6)
    assert a["targets"]["time_ratio_to_paper"]["value"] == pytest.approx(2.5 / 2.0)
    assert a["targets"]["time_ratio_to_paper"]["met"]
    assert a["detection_delay_ms_p95"] == pytest.approx(4.0)
    doc = {"seeds": 6, "compare": comp}
    md = markdown(doc)
    assert "| paper | 1/2 | 1/3 | 0/1 |" not in md  # the > 1 m/s bin has one contact in the paper rows
    assert "| paper | 1/2 | 1/3 | 1/1 | seed 0 |" in md and "NOT met" in md
    plot_bins(doc, tmp_path / "bins.png")
    assert (tmp_path / "bins.png").stat().st_size > 1000


def test_quasi_static_over_uses_each_regions_limit() -> None:
    row = {"iso": {"hand": {"quasi_static_peak_n": 150.0}, "forearm": {"quasi_static_peak_n": 150.0}}}
    assert quasi_static_over(row) == ["hand"]  # hand 140 N, forearm 160 N


def test_safety_variants_with_a_camera_kill_are_refused_not_dropped(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """--safety runs no camera-killed twins: asked for both, the suite refuses (exit 2, says what to do)
    instead of running the variants without the kill; nothing is written."""
    from softarm.cli import main

    out = tmp_path / "s"
    rc = main(["experiment", "suite", "--out", str(out), "--seeds", "1", "--safety", "yield,detect",
               "--camera-kill-before", "0.5", "--workers", "1"])
    assert rc == 2 and "--params" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())
