"""The 2-D C-space simulator and the paper's Fig. 7 / Fig. 8 claims on the shipped scenarios."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from sim.cspace import Ellipse, Run, load_scenario, run_scenario
from sim.cspace.metrics import squared_jerk_integral
from sim.cspace.sweep import at_speed, sweep_update_period
from sim.experiments.cspace_common import scenario_path
from sim.experiments.fig7 import straightness
from softarm.cli import main

MOVING = ["rs", "md", "pd"]


def test_ellipse_geometry_and_raster() -> None:
    circle = Ellipse((0.2, -0.1), (0.3, 0.3), velocity=(1.0, 0.0))
    assert circle.clearance(np.array([0.2, 0.5]), 0.0) == pytest.approx(0.3, abs=1e-4)
    assert circle.clearance(np.array([0.2, -0.1]), 0.0) == pytest.approx(-0.3, abs=1e-4)
    assert bool(circle.contains(np.array([1.2, -0.1]), 1.0))  # moved 1 rad in 1 s
    e = Ellipse((0.0, 0.0), (0.4, 0.1), angle_rad=np.pi / 2)
    assert bool(e.contains(np.array([0.0, 0.35]), 0.0)) and not bool(e.contains(np.array([0.35, 0.0]), 0.0))
    axes = (np.linspace(-0.995, 0.995, 200), np.linspace(-0.995, 0.995, 200))
    snap = e.rasterise(axes, 0.0, seq=3)
    assert snap.seq == 3 and snap.stamp == 0.0
    assert snap.occupied.sum() * 0.01**2 == pytest.approx(np.pi * 0.04, rel=0.03)


def test_squared_jerk_of_a_step_and_a_ramp() -> None:
    dt = 0.01
    ramp = np.stack([np.arange(100) * dt * 2.0, np.zeros(100)], axis=1)  # jerk 2 for 0.99 s
    assert squared_jerk_integral(ramp, dt) == pytest.approx(4.0 * 0.99)
    step = np.zeros((10, 2))
    step[5:, 0] = 1.0  # a 1 rad/s^2 step: one jerk sample of 1/dt
    assert squared_jerk_integral(step, dt) == pytest.approx(1.0 / dt)


@pytest.fixture(scope="module")
def fig7() -> dict[str, Run]:
    return run_scenario(load_scenario(scenario_path("fig7")))


@pytest.fixture(scope="module")
def fig8() -> dict[str, Run]:
    return run_scenario(load_scenario(scenario_path("fig8")))


def test_fig7_static_obstacle_avoided_by_every_method(fig7: dict[str, Run]) -> None:
    sc = load_scenario(scenario_path("fig7"))
    assert set(fig7) == {"rs", "cog", "rel", "md", "pd"}
    for name, r in fig7.items():
        assert not r.collided, name
        assert r.time_to_target_s is not None, name
        assert r.metrics.min_clearance >= sc.safe_distance, name


def test_fig7_no_force_beyond_radius_and_straight_there(fig7: dict[str, Run]) -> None:
    sc = load_scenario(scenario_path("fig7"))
    for name, r in fig7.items():
        iv = r.force_interval()
        assert iv is not None, name
        a, b = iv
        assert a > 10 and b < len(r.t) - 10, name  # Start -> A and B -> Target both exist
        assert np.all(r.f_r[:a] == 0.0) and np.all(r.f_r[b + 1:] == 0.0), name
        assert straightness(r, a, sc.target) < 1e-9, name  # Start to A on the start-target line
        # the obstacle is beyond the radius until A (true geometry; the raster is finer than the margin)
        assert np.all(r.clearance[:a] > sc.cforce.radius_rad - 0.1), name
        assert r.clearance[a] < sc.cforce.radius_rad + 0.05, name
    # the static obstacle gives no moving-obstacle term: MD, PD and COG follow F_RS exactly (as in the paper)
    for name in ("cog", "md", "pd"):
        assert np.array_equal(fig7[name].q, fig7["rs"].q), name


def test_fig8_fast_obstacle_rs_collides_md_pd_evade(fig8: dict[str, Run]) -> None:
    assert fig8["rs"].collided
    assert not fig8["md"].collided and not fig8["pd"].collided
    assert fig8["md"].time_to_target_s is not None and fig8["pd"].time_to_target_s is not None


def test_fig8_pd_sooner_md_smoother(fig8: dict[str, Run]) -> None:
    md, pd = fig8["md"].metrics, fig8["pd"].metrics
    assert pd.time_to_target_s is not None and md.time_to_target_s is not None
    assert pd.time_to_target_s < md.time_to_target_s
    assert md.smoothness < pd.smoothness


def test_fig8_rs_avoids_the_same_obstacle_when_slow_or_seen_often() -> None:
    sc = load_scenario(scenario_path("fig8"))
    slow = at_speed(sc, 0.4, sc.sweep.meet_time_s)
    assert not run_scenario(slow, ["rs"])["rs"].collided


def test_critical_speed_falls_with_update_period() -> None:
    sc = load_scenario(scenario_path("fig8"))
    sc = dataclasses.replace(sc, sweep=dataclasses.replace(sc.sweep, update_periods_s=(0.02, 0.1, 0.25),
                                                           iterations=5))
    pts = sweep_update_period(sc)
    crit = [p.critical_speed for p in pts]
    assert not any(p.saturated for p in pts)
    assert crit[0] > crit[1] > crit[2] > 0.0
    speed = float(np.linalg.norm(sc.obstacle.velocity))
    assert crit[1] < speed  # the Fig. 8 obstacle is faster than F_RS can handle at its Δt


def test_cli_writes_results_and_figures(tmp_path: Path) -> None:
    assert main(["experiment", "fig7", "--out", str(tmp_path / "f7"), "--methods", "rs,md"]) == 0
    res = json.loads((tmp_path / "f7" / "results.json").read_text())
    assert set(res["methods"]) == {"rs", "md"}
    assert set(res["methods"]["rs"]) == {"collided", "time_to_target_s", "min_clearance", "path_length",
                                          "smoothness"}
    assert res["force_points"]["rs"]["A_time_s"] < res["force_points"]["rs"]["B_time_s"]
    assert res["scenario"]["name"] == "fig7"
    assert (tmp_path / "f7" / "fig7.png").stat().st_size > 10_000
    assert main(["experiment", "fig8", "--out", str(tmp_path / "f8"), "--methods", "rs,pd"]) == 0
    res8 = json.loads((tmp_path / "f8" / "results.json").read_text())
    assert res8["methods"]["rs"]["collided"] is True and res8["methods"]["rs"]["time_to_target_s"] is None
    assert (tmp_path / "f8" / "fig8.png").exists()


def test_scenario_errors_name_the_field(tmp_path: Path) -> None:
    from controller.config import ConfigError

    p = tmp_path / "bad.yaml"
    text = scenario_path("fig7").read_text().replace("distance_fn: linear", "distance_fn: cubic")
    p.write_text(text)
    with pytest.raises(ConfigError, match="distance_fn"):
        load_scenario(p)
