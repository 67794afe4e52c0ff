"""The hand scenario's claims (Fig. 12), through the simulated camera on a 24^3 grid, plus the ISO check.

- at the configured camera rate (30 Hz, 60 ms latency, noise, invalid pixels) and a hand speed of 0.5 m/s
  (the ``slow`` case walks into the arm's path), the arm never touches the hand under MAX or CF-VST; the
  combined policy (soft while moving *and* near the hand) may graze it: at 30 % P_t the muscles cannot
  deliver the evasive torque the C-Force asks for — we only require it to stay within ISO/TS 15066;
- the ``fast`` hand (2 m/s strike, too fast for the camera) makes contact under every policy, with a
  lower contact force under CF-VST and the combined policy than under MAX.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim.experiments.hand import run_hand_experiment
from sim.experiments.hand_scenario import HandScenario, iso_check


@pytest.fixture(scope="module")
def hand(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out: Path = tmp_path_factory.mktemp("hand")
    doc = run_hand_experiment(out, grid=24, plots=False)
    assert (out / "results.json").exists()
    return dict(doc["cases"])


def test_slow_hand_is_never_touched(hand: dict[str, Any]) -> None:
    sc = hand["slow"]["scenario"]
    assert sc["speed_mps"] == pytest.approx(0.5)
    for pol, m in hand["slow"]["policies"].items():
        assert m["camera_frames"] > 100
        assert max(m["max_f_r_nm"]) > 1.0, pol  # the camera saw the hand and the C-Force acted
        assert m["within_iso"], pol
        assert not m["contact"], pol
        # with damping along F_R (hand_config) the arm keeps a margin, not a graze (~6 cm at 24^3 for all
        # three policies; 0.5-4.8 cm at 32^3 and a 34 N graze under combined at 24^3 without it)
        assert m["min_clearance_m"] > 0.03, pol


def test_slow_hand_task_completes_after_it_leaves(hand: dict[str, Any]) -> None:
    for pol, m in hand["slow"]["policies"].items():
        assert m["time_to_target_s"] is not None, pol


def test_fast_hand_contact_force_lower_under_cf_vst_than_max(hand: dict[str, Any]) -> None:
    p = hand["fast"]["policies"]
    for pol in p:
        assert p[pol]["contact"], pol
        assert "hand" in p[pol]["iso"]
    assert p["CF-VST"]["peak_force_n"] < p["MAX"]["peak_force_n"]
    assert p["combined"]["peak_force_n"] < p["MAX"]["peak_force_n"]
    assert p["CF-VST"]["min_stiffness_pct"] == pytest.approx(30.0, abs=1.0)
    assert p["MAX"]["min_stiffness_pct"] == pytest.approx(100.0, abs=0.5)


def test_iso_check_splits_transient_and_quasi_static() -> None:
    t = np.arange(0.0, 2.0, 0.001)
    f = np.where((t > 0.2) & (t < 0.21), 250.0, 0.0) + np.where(t > 1.0, 150.0, 0.0)
    iso = iso_check({"hand": (t, f)})["hand"]
    assert iso["transient_peak_n"] == pytest.approx(250.0)
    assert iso["quasi_static_peak_n"] == pytest.approx(150.0)
    assert not iso["within_limits"]  # 150 N > 140 N quasi-static for the hand
    iso = iso_check({"forearm": (t, f)})["forearm"]
    assert iso["within_limits"]  # forearm: 320 / 160 N
    assert iso_check({"hand": (t, np.zeros_like(t))}) == {}


def test_hand_mount_profile() -> None:
    sc = HandScenario(hand_from=(0.7, 0.4), hand_to=(0.2, 0.4), speed_mps=0.5, t_enter_s=1.0, dwell_s=1.0)
    assert np.allclose(sc.mount(0.5)[0], (0.7, 0.4))
    p, v = sc.mount(1.5)
    assert np.allclose(p, (0.45, 0.4)) and np.allclose(v, (-0.5, 0.0))
    assert np.allclose(sc.mount(2.5)[0], (0.2, 0.4))
    assert np.allclose(sc.mount(3.5)[1], (0.5, 0.0))
