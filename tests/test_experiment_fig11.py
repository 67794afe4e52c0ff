"""Fig. 11: the real arm through targets in a 3-D C-space with an injected ellipsoid C-obstacle."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.experiments.fig11 import Fig11Scenario, clearance, ellipsoid_snapshot, run_fig11, surface_points


def test_trajectory_in_cfree_and_reachable_targets_reached(tmp_path: Path) -> None:
    doc = run_fig11(tmp_path, plots=False)
    res = doc["targets"]
    assert len(res) == 4
    for r in res:
        assert not r["collided"], r
        assert r["min_clearance_rad"] > 0.0
    # T1-T3: reachable (in C-free, away from the obstacle's reach); the straight lines to T1 and T3 cross it
    for r in res[:3]:
        assert r["target_in_cfree"] and r["reached"], r
        assert max(r["max_f_r_nm"]) > 1.0  # the C-Force acted on the way
    # T4 lies 0.2 rad from the obstacle, inside the C-Force radius: the paper's first undesired equilibrium
    assert res[3]["target_in_cfree"] and not res[3]["reached"]
    assert "equilibrium 1" in res[3]["stalled"]


def test_injected_snapshot_and_clearance() -> None:
    sc = Fig11Scenario()
    snap = ellipsoid_snapshot(sc, np.ones(3))
    assert snap.occupied.shape == (32, 32, 32)
    c = snap.occupied_centres()
    assert np.all(np.sum((c / np.asarray(sc.semi_axes)) ** 2, axis=1) <= 1.0)
    surf = surface_points(sc)
    d = clearance(sc, np.array([[0.0, 0.0, 0.0], [0.6, 0.0, 0.0]]), surf)
    assert d[0] < 0 and abs(d[1] - 0.25) < 0.02
