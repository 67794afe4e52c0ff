"""Run one C-Force method on a scenario: point dynamics stepped at dt, the obstacle re-rasterised every
update period (the only moments the algorithm learns where it truly is), stop at the target or a collision."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from controller.cforce import make_cforce
from controller.perception.cobstacle import CObstacleSnapshot, grid_axes
from sim.cspace.metrics import Metrics, metrics_of
from sim.cspace.scenario import Scenario

FloatArray = NDArray[np.float64]


def clip_norm(v: FloatArray, limit: float) -> FloatArray:
    n = float(np.hypot(v[0], v[1]))
    return v * (limit / n) if n > limit else v


@dataclass
class Run:
    method: str
    dt: float
    t: FloatArray
    q: FloatArray
    qd: FloatArray
    acc: FloatArray
    f_r: FloatArray
    clearance: FloatArray
    update_times: FloatArray
    """Stamps of the snapshots the algorithm received (dashed ellipses in the figures)."""
    collided: bool
    time_to_target_s: float | None
    metrics: Metrics = field(init=False)

    def __post_init__(self) -> None:
        self.metrics = metrics_of(self)

    def force_interval(self, eps: float = 1e-12) -> tuple[int, int] | None:
        """First and last step index where the C-Force acts (points A and B of Fig. 7)."""
        on = np.nonzero(np.linalg.norm(self.f_r, axis=1) > eps)[0]
        return (int(on[0]), int(on[-1])) if on.size else None


def run_method(sc: Scenario, method: str) -> Run:
    cf = make_cforce(sc.cforce_for(method))
    axes = grid_axes(list(sc.limits_rad), sc.grid)
    axes2 = (axes[0], axes[1])
    m = sc.mobility
    q = np.asarray(sc.start, dtype=float)
    qd = np.zeros(2)
    target = np.asarray(sc.target, dtype=float)
    steps = int(round(sc.duration_s / sc.dt_s))
    every = max(1, int(round(sc.update_period_s / sc.dt_s)))
    ts, qs, qds, accs, frs, clr, upd = [], [], [], [], [], [], []
    snap: CObstacleSnapshot | None = None
    collided, reached = False, None
    for k in range(steps + 1):
        t = round(k * sc.dt_s, 9)
        if k % every == 0:
            snap = sc.obstacle.rasterise(axes2, t, seq=k // every)
            upd.append(t)
        c = sc.obstacle.clearance(q, t)
        f = cf(snap, q, qd, t)
        v_des = clip_norm(m.kp * (target - q), m.max_velocity)
        a = clip_norm(m.kv * (v_des - qd) + f, m.max_accel)
        ts.append(t)
        qs.append(q.copy())
        qds.append(qd.copy())
        accs.append(a)
        frs.append(f)
        clr.append(c)
        if c < 0.0:
            collided = True
            break
        if float(np.linalg.norm(target - q)) < sc.target_tolerance:
            reached = t
            break
        qd = clip_norm(qd + a * sc.dt_s, m.max_velocity)
        q = q + qd * sc.dt_s
    return Run(method, sc.dt_s, np.asarray(ts), np.asarray(qs), np.asarray(qds), np.asarray(accs),
               np.asarray(frs), np.asarray(clr), np.asarray(upd), collided, reached)


def run_scenario(sc: Scenario, methods: list[str] | None = None) -> dict[str, Run]:
    """Every method of the scenario (or the given ones) on the same start, target and obstacle."""
    return {name: run_method(sc, name) for name in (methods or list(sc.methods))}
