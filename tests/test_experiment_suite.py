"""The scenario suite: seeded approaches, deterministic results, summary per method x policy."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.config import load_config
from controller.control.arm_model import ArmModel
from sim.experiments.hand_scenario import HandScenario, clearance, start_clearance
from sim.experiments.suite import MIN_START_CLEARANCE_M, SPEED_RANGE, _draw, draw_scenario, run_suite


def test_draw_scenario_is_seeded_and_varied() -> None:
    arm = ArmModel.from_config(load_config().robot)
    a, b = draw_scenario(7, arm), draw_scenario(7, arm)
    assert a == b
    drawn = [draw_scenario(s, arm) for s in range(40)]
    assert len({d.hand_to for d in drawn}) == 40
    assert {d.region for d in drawn} == {"hand", "forearm"}
    assert all(SPEED_RANGE[0] <= d.speed_mps <= SPEED_RANGE[1] for d in drawn)
    assert all(d.hand_from[1] >= 0.0 for d in drawn)  # never starts inside the table


def test_no_body_starts_on_the_arm() -> None:
    """A drawn body starts at least MIN_START_CLEARANCE_M clear of the arm at q_a (seeds 37, 42, 69 used to
    start inside it, pinned at joint 1's hard stop before the controller ran); the rule is the plant's own
    geometry: the first recorded clearance of a run agrees with start_clearance."""
    cfg = load_config()
    arm = ArmModel.from_config(cfg.robot)
    drawn = {s: draw_scenario(s, arm) for s in range(120)}
    assert all(start_clearance(arm, sc) >= MIN_START_CLEARANCE_M for sc in drawn.values())
    # the rejected first draws were on the arm; a redraw keeps the seed (the plant and noise derive from it)
    assert all(drawn[s].seed == s for s in (37, 42, 69))
    for s in (37, 42, 69):
        first = _draw(np.random.default_rng(s), s, arm, HandScenario(t_move_s=0.4, duration_s=5.0))
        assert start_clearance(arm, first) < 0.0 and drawn[s] != first
    # untouched seeds keep their approach: seed 7 is the same draw as without the rule
    assert drawn[7] == draw_scenario(7, arm)
    # start_clearance is the plant's clearance at t = 0 (body at hand_from, arm at q_a)
    from sim.experiments.hand_scenario import _bodies
    from sim.plant.arm import SoftArmPlant

    for sc in (drawn[3], HandScenario(hand_from=(0.1, 0.2), hand_to=(0.5, 0.5), region="forearm")):
        plant = SoftArmPlant(cfg, seed=1, q0=sc.q_a)
        parts = _bodies(plant, sc)
        assert abs(clearance(plant, parts) - start_clearance(arm, sc)) < 1e-6
    # a body placed on the arm is negative
    assert start_clearance(arm, HandScenario(hand_from=tuple(arm.joint_positions(np.asarray(HandScenario().q_a))[2]),
                                             hand_to=(0.0, 1.0))) < 0.0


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
