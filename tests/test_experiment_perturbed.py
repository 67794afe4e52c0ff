"""Table I on perturbed plants and the camera sweep: the pieces that decide what those experiments report."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.config import load_config
from controller.control.arm_model import ArmModel
from sim.experiments.camera_sweep import cell_summary, sweep_scenarios
from sim.experiments.paper import paper_config
from sim.experiments.table1 import STRATEGIES, Table1Task, _run, orderings, step_config
from sim.plant.perturb import TABLE1_PERTURBATIONS, Perturbation, perturbed_camera


def _res(peaks: dict[str, float], ov: dict[str, float] | None = None) -> dict[str, dict[str, float]]:
    ov = ov or {"MAX": 0.1, "MIN": 1.7, "V-VST": 1.2, "CF-VSTa": 0.1, "CF-VSTb": 0.1}
    imp = {"MAX": 100.0, "MIN": 90.0, "V-VST": 101.0, "CF-VSTa": 90.0, "CF-VSTb": 20.0}
    return {k: {"overshoot_pct": ov[k], "mean_error_rad": 0.05, "peak_force_n": peaks[k], "impulse_3s_ns": imp[k]}
            for k in STRATEGIES}


def test_orderings_are_strict() -> None:
    ok = _res({"MAX": 270.0, "MIN": 266.0, "V-VST": 264.0, "CF-VSTa": 269.9, "CF-VSTb": 147.0})
    assert all(orderings(ok).values()) and len(orderings(ok)) == 6
    # 0.1 % above MAX is a failure of "highest at MAX", not rounded into a pass
    close = _res({"MAX": 270.0, "MIN": 266.0, "V-VST": 264.0, "CF-VSTa": 270.3, "CF-VSTb": 147.0})
    assert orderings(close)["peak highest at MAX"] is False
    flat = _res({"MAX": 270.0, "MIN": 266.0, "V-VST": 264.0, "CF-VSTa": 269.0, "CF-VSTb": 147.0},
                {"MAX": 0.1, "MIN": 1.0, "V-VST": 1.2, "CF-VSTa": 0.1, "CF-VSTb": 0.1})
    assert orderings(flat)["overshoot MAX < V-VST < MIN"] is False
    assert orderings({"MAX": ok["MAX"]}) == {}


def test_table1_perturbations_cover_the_issue_set() -> None:
    names = [p.name for p in TABLE1_PERTURBATIONS]
    assert names[0] == "nominal" and len(names) == 10 and len(set(names)) == 10
    assert {p.valve_lag_scale for p in TABLE1_PERTURBATIONS} >= {0.7, 1.5}
    assert {p.muscle_force_scale for p in TABLE1_PERTURBATIONS} >= {0.85, 1.15}
    cfg = load_config()
    lat = next(p for p in TABLE1_PERTURBATIONS if p.camera_latency_ms == 90.0)
    assert perturbed_camera(cfg, lat).camera.latency_ms == 90.0
    assert perturbed_camera(cfg, Perturbation()) is cfg


def test_perturbed_plant_moves_differently_under_the_nominal_controller() -> None:
    cfg = step_config(paper_config())
    task = Table1Task(settle_s=0.2, free_s=0.4)
    heavy = Perturbation((1.2, 1.2, 1.2), 0.85, 1.5, "heavy")
    a = _run(cfg, task, "MAX", False, None)
    b = _run(cfg, task, "MAX", False, None, heavy)
    n = min(len(a.q), len(b.q))
    assert np.max(np.abs(a.q[:n] - b.q[:n])) > 0.01  # the plant differs ...
    assert a.q_ref[-1] == pytest.approx(task.q_target) and b.q_ref[-1] == pytest.approx(task.q_target)


def test_sweep_seeds_are_the_fast_hands_and_cells_count_by_bin() -> None:
    arm = ArmModel.from_config(load_config().robot)
    scs = sweep_scenarios(6, arm)
    assert len(scs) == 6 and all(0.5 <= s.speed_mps <= 2.0 for s in scs)
    assert [s.seed for s in scs] == [s.seed for s in sweep_scenarios(6, arm)]
    speeds = {s.seed: s.speed_mps for s in scs}
    rows = [{"seed": s.seed, "contact": i % 2 == 0, "peak_force_n": 100.0 + i, "within_iso": i != 0,
             "time_to_target_s": 2.0 if i < 4 else None} for i, s in enumerate(scs)]
    c = cell_summary(30.0, 60.0, rows, speeds)
    assert c["contacts"] == 3 and c["runs"] == 6 and c["peak_force_n_max"] == pytest.approx(104.0)
    assert sum(int(v.split("/")[1]) for v in c["contacts_by_bin"].values()) == 6
    assert c["share_within_iso"] == pytest.approx(5 / 6) and c["share_reached"] == pytest.approx(4 / 6)


def test_paper_config_pins_the_reproductions_whatever_the_defaults() -> None:
    """A user config that changes the field does not move the paper's rows: paper_config restates them."""
    odd = replace(load_config(), cforce=replace(load_config().cforce, ks=3.0, taper=True))
    p = paper_config(odd)
    assert p.cforce.ks == 0.02 and not p.cforce.taper and p.stiffness.k2 == 1.0 and p.control.cforce_leash_rad == 0.0


def test_every_perturbed_plant_gets_its_own_directory() -> None:
    from sim.experiments.table1_perturbed import _slug

    slugs = [_slug(p.name) for p in TABLE1_PERTURBATIONS]
    assert len(set(slugs)) == len(slugs)
