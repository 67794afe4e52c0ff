"""Critical obstacle speed vs update period: the fastest obstacle one method still avoids (paper §V-2).

The obstacle keeps its course: its direction and the point it passes at ``meet_time_s`` stay fixed while its
speed changes (a collision course with the manipulator's free path), so only speed and Δt vary. Bisection
assumes "collides" is monotone in speed along that course.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from sim.cspace.run import run_method
from sim.cspace.scenario import Scenario


def at_speed(sc: Scenario, speed: float, meet_time_s: float) -> Scenario:
    v = np.asarray(sc.obstacle.velocity, dtype=float)
    n = float(np.linalg.norm(v))
    if n == 0.0:
        raise ValueError("the sweep needs a moving obstacle (its velocity gives the course)")
    meet = sc.obstacle.centre_at(meet_time_s)
    new_v = v / n * speed
    c0 = meet - new_v * meet_time_s
    return sc.with_obstacle(velocity=(float(new_v[0]), float(new_v[1])), centre=(float(c0[0]), float(c0[1])))


def collides(sc: Scenario, method: str) -> bool:
    return run_method(sc, method).collided


@dataclass(frozen=True)
class SweepPoint:
    update_period_s: float
    critical_speed: float
    """Largest speed found collision-free (lower bracket); 0 when even the slowest collides."""
    bracket: tuple[float, float]
    saturated: bool
    """True when no collision happened up to speed_hi (the true critical speed is higher)."""


def critical_speed(sc: Scenario, method: str, speed_hi: float, iterations: int, meet_time_s: float) -> SweepPoint:
    lo, hi = 0.0, speed_hi
    if not collides(at_speed(sc, hi, meet_time_s), method):
        return SweepPoint(sc.update_period_s, hi, (hi, hi), True)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if collides(at_speed(sc, mid, meet_time_s), method):
            hi = mid
        else:
            lo = mid
    return SweepPoint(sc.update_period_s, lo, (lo, hi), False)


def sweep_update_period(sc: Scenario) -> list[SweepPoint]:
    sw = sc.sweep
    return [critical_speed(dataclasses.replace(sc, update_period_s=p), sw.method, sw.speed_hi, sw.iterations,
                           sw.meet_time_s) for p in sw.update_periods_s]
