"""``softarm tune``: a declarative search space checked against the config schema, the objectives, a short
study in SQLite that resumes, refuses other settings, and ends in a front plot and a snippet check-config takes."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import yaml

from controller.config import config_from_dict, load_config
from sim.experiments.tune import (
    HAND_TUNED,
    SPACE,
    Knob,
    TuneError,
    TuneSetup,
    objectives,
    params_from_snippet,
    snippet,
    space_for,
    validate_space,
)
from softarm.cli import main

needs_optuna = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                  reason="Optuna is not installed: pip install 'softarm[cluster]' (.ci/run does)")


def test_search_space_matches_the_config_schema() -> None:
    validate_space(SPACE)
    assert {k.key for k in SPACE} <= set(HAND_TUNED)
    with pytest.raises(TuneError, match="not a configuration key"):
        validate_space([Knob("cforce.no_such_gain", 0.0, 1.0)])
    with pytest.raises(TuneError, match="schema"):
        validate_space([Knob("control.cforce_damping", 0.0, 1000.0)])  # schema: <= 100
    with pytest.raises(TuneError, match="hand-tuned"):
        validate_space([Knob("cforce.ks", 1.0, 2.0)])  # today's 0.6 must be a point of the space
    cf = {k.key for k in space_for(["CF-VST"])}
    assert "stiffness.k2" in cf and "stiffness.gamma" not in cf  # only knobs that act under the policies
    assert {"stiffness.k1", "stiffness.gamma"} <= {k.key for k in space_for(["combined"])}
    with pytest.raises(TuneError, match="unknown knob"):
        space_for(["MAX"], ["cforce.nope"])


def test_objectives_count_unreached_targets_as_the_whole_window() -> None:
    rows = [{"contact": False, "within_iso": True, "peak_force_n": 0.0, "time_to_target_s": 1.0},
            {"contact": True, "within_iso": False, "peak_force_n": 400.0, "time_to_target_s": None}]
    o = objectives(rows, duration_s=5.0, t_move_s=0.4)
    assert o == {"contact_share": 0.5, "within_iso_share": 0.5, "peak_force_n_mean": 200.0,
                 "task_time_s_mean": pytest.approx((1.0 + 4.6) / 2)}


def test_snippet_reproduces_the_trial_and_loads() -> None:
    params = {"cforce.ks": 0.25, "cforce.radius_rad": 0.4, "cforce.taper": False, "control.cforce_damping": 7.5,
              "control.cforce_leash_rad": 0.05, "stiffness.k2": 0.9}
    snip = snippet(params, TuneSetup(methods=("pd",), policies=("CF-VST",)))
    cfg = config_from_dict(snip)
    assert (cfg.cforce.method, cfg.cforce.ks, cfg.cforce.radius_rad, cfg.cforce.taper) == ("pd", 0.25, 0.4, False)
    assert (cfg.control.cforce_damping, cfg.control.cforce_leash_rad) == (7.5, 0.05)
    assert (cfg.stiffness.policy, cfg.stiffness.k2, cfg.stiffness.min_pct) == ("cf_vst", 0.9, 30.0)
    assert cfg.cforce.max_force_nm == (40.0, 20.0, 8.0)  # the experiments' clamp comes along
    back = params_from_snippet(snip)
    assert back["cforce.ks"] == 0.25 and "cforce.method" not in back and "stiffness.policy" not in back
    with pytest.raises(TuneError, match="cforce.ks"):
        params_from_snippet({"cforce": {"ks": -1}})


@needs_optuna
def test_short_study_resumes_and_writes_a_snippet_check_config_accepts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "tune"
    base = ["tune", "--out", str(out), "--seeds", "1", "--first-seed", "1003", "--duration", "2.0",
            "--workers", "1", "--knobs", "cforce.ks,control.cforce_damping"]
    assert main([*base, "--trials", "2"]) == 0
    first = json.loads((out / "front.json").read_text())
    assert first["complete_trials"] == 2 and (out / "study.db").exists() and (out / "front.png").stat().st_size
    assert first["hand_tuned"]["trial"] == 0
    assert first["hand_tuned"]["params"] == {"cforce.ks": 0.6, "control.cforce_damping": 5.0}
    rows = [json.loads(x) for x in (out / "trial_rows.jsonl").read_text().splitlines()]
    assert sorted(r["trial"] for r in rows) == [0, 1] and {r["seed"] for r in rows} == {1003}

    # resumed: the two complete trials are kept, one more is run
    assert main([*base, "--trials", "3"]) == 0
    again = json.loads((out / "front.json").read_text())
    assert again["complete_trials"] == 3
    # other trial settings into the same study: refused
    assert main([*base[:-2], "--knobs", "cforce.ks", "--trials", "4"]) == 2
    assert "other settings" in capsys.readouterr().err
    # a setup in which every run fails stops the study at once instead of failing trial after trial
    def broken(*_a: object, **_k: object) -> None:
        raise RuntimeError("plant exploded")

    monkeypatch.setattr("sim.experiments.executors.run_hand", broken)  # --workers 1: runs in this process
    assert main([*base, "--trials", "5", "--study", "broken"]) == 2
    monkeypatch.undo()
    assert "stopping the study" in capsys.readouterr().err
    # watching without running
    assert main(["tune", "--out", str(out), "--report"]) == 0
    assert "#2" in capsys.readouterr().out

    chosen = out / "chosen.yaml"
    assert main(["check-config", str(chosen)]) == 0
    snip = yaml.safe_load(chosen.read_text())
    cfg = load_config(chosen)
    trial = again["chosen"]["params"]
    # the snippet leaves out keys at their defaults: CF-VST is the shipped policy, so the loaded config has it
    # whether or not the snippet names it
    assert cfg.cforce.ks == pytest.approx(trial["cforce.ks"]) and cfg.stiffness.policy == "cf_vst"
    assert snip.get("stiffness", {}).get("policy", "cf_vst") == "cf_vst"
    assert cfg.control.cforce_damping == pytest.approx(trial["control.cforce_damping"])
