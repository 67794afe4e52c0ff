"""A simulated plant that differs from the controller's model: scaled link masses, muscle force, valve lag.

The controller keeps the nominal configuration (as on a real robot, whose model is never exact); only the
plant is built from :func:`perturbed_config`. Muscle force scales with the muscle's cross-section, so a
force factor f is r0 * sqrt(f) (the Tondu-Lopez force is linear in pi r0^2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from controller.config import Config


@dataclass(frozen=True)
class Perturbation:
    mass_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    muscle_force_scale: float = 1.0
    valve_lag_scale: float = 1.0
    name: str = "nominal"
    camera_latency_ms: float | None = None
    """The simulated camera's latency (None: as configured); the controller is not told (Table I's set)."""


def perturbed_config(cfg: Config, p: Perturbation) -> Config:
    """``cfg`` with the plant-side figures perturbed (use it for ``SoftArmPlant`` only)."""
    links = tuple(replace(link, mass_kg=link.mass_kg * s) for link, s in zip(cfg.robot.links, p.mass_scale,
                                                                               strict=True))
    return replace(cfg, robot=replace(cfg.robot, links=links),
                   muscles=replace(cfg.muscles, r0_m=cfg.muscles.r0_m * math.sqrt(p.muscle_force_scale)),
                   plant=replace(cfg.plant, valve_lag_s=cfg.plant.valve_lag_s * p.valve_lag_scale))


def perturbed_camera(cfg: Config, p: Perturbation) -> Config:
    """``cfg`` with the simulated camera's latency perturbed (use it for the camera simulation only)."""
    if p.camera_latency_ms is None:
        return cfg
    return replace(cfg, camera=replace(cfg.camera, latency_ms=p.camera_latency_ms))


#: Table I on a perturbed plant (docs/experiments.md): each factor alone, then the two combinations that
#: hurt a model most, the controller nominal throughout
TABLE1_PERTURBATIONS: tuple[Perturbation, ...] = (
    Perturbation(name="nominal"),
    Perturbation((1.2, 1.2, 1.2), name="mass+20"),
    Perturbation((0.8, 0.8, 0.8), name="mass-20"),
    Perturbation(muscle_force_scale=1.15, name="force+15"),
    Perturbation(muscle_force_scale=0.85, name="force-15"),
    Perturbation(valve_lag_scale=0.7, name="lag x0.7"),
    Perturbation(valve_lag_scale=1.5, name="lag x1.5"),
    Perturbation(name="camera 90 ms", camera_latency_ms=90.0),
    Perturbation((1.2, 1.2, 1.2), 0.85, 1.5, "mass+20 force-15 lag x1.5 camera 90 ms", 90.0),
    Perturbation((0.8, 0.8, 0.8), 1.15, 0.7, "mass-20 force+15 lag x0.7"),
)

#: the robustness set of the contact observer (docs/safety.md): link masses +-20 %, muscle force +-15 %,
#: valve lag x0.7 / x1.5, in the combinations that hurt the model most (gravity and inertia errors add up
#: when the masses are heavier and the muscles weaker, and the other way round)
PERTURBATIONS: tuple[Perturbation, ...] = (
    Perturbation(name="nominal"),
    Perturbation((1.2, 1.2, 1.2), 0.85, 1.0, "mass+20 force-15"),
    Perturbation((0.8, 0.8, 0.8), 1.15, 1.0, "mass-20 force+15"),
    Perturbation((1.2, 1.2, 1.2), 0.85, 0.7, "mass+20 force-15 lag x0.7"),
    Perturbation((1.2, 1.2, 1.2), 0.85, 1.5, "mass+20 force-15 lag x1.5"),
    Perturbation((0.8, 0.8, 0.8), 1.15, 0.7, "mass-20 force+15 lag x0.7"),
    Perturbation((0.8, 0.8, 0.8), 1.15, 1.5, "mass-20 force+15 lag x1.5"),
    Perturbation((1.2, 0.8, 1.2), 1.15, 1.5, "mass +-20 mixed force+15 lag x1.5"),
    Perturbation((0.8, 1.2, 0.8), 0.85, 0.7, "mass -+20 mixed force-15 lag x0.7"),
)
