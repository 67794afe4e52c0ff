"""Scenarios from YAML: start, target, mobility, the ellipse obstacle, the update period and the gains."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from controller.config.cforce import CForceConfig
from controller.config.schema import ConfigError, build
from sim.cspace.obstacle import Ellipse


@dataclass(frozen=True)
class Mobility:
    """Point manipulator: a_cmd = kv (v_des - qd) + F_R, v_des = kp (target - q); |v| <= max_velocity and
    |a| <= max_accel (Euclidean norms, so a free path stays straight)."""

    max_velocity: float = 0.5
    max_accel: float = 3.0
    kp: float = 2.0
    kv: float = 6.0


@dataclass(frozen=True)
class Sweep:
    update_periods_s: tuple[float, ...] = (0.02, 0.05, 0.1, 0.2, 0.3)
    speed_hi: float = 3.0
    iterations: int = 8
    method: str = "rs"
    meet_time_s: float = 1.7
    """The obstacle passes its position at this time whatever its speed (see sweep.py)."""


@dataclass(frozen=True)
class Scenario:
    name: str
    start: tuple[float, float]
    target: tuple[float, float]
    obstacle: Ellipse
    update_period_s: float
    mobility: Mobility = field(default_factory=Mobility)
    limits_rad: tuple[float, float] = (1.0, 1.0)
    grid: int = 80
    dt_s: float = 0.002
    duration_s: float = 12.0
    target_tolerance: float = 0.02
    safe_distance: float = 0.05
    cforce: CForceConfig = field(default_factory=lambda: CForceConfig(taper=False))
    """The paper's field: untapered, whatever the shipped default (docs/safety.md "Shipped defaults")."""
    methods: dict[str, dict[str, Any]] = field(default_factory=dict)
    """method name -> CForceConfig overrides (gains), e.g. {'pd': {'k': 0.05}}."""
    sweep: Sweep = field(default_factory=Sweep)

    def cforce_for(self, method: str) -> CForceConfig:
        over = dict(self.methods.get(method) or {})
        return dataclasses.replace(self.cforce, method=method, **over)

    def with_obstacle(self, **changes: Any) -> Scenario:
        return dataclasses.replace(self, obstacle=dataclasses.replace(self.obstacle, **changes))

    def to_dict(self) -> dict[str, Any]:
        """Plain data (for results.json); the obstacle angle in degrees, as in the YAML."""
        d = dataclasses.asdict(self)
        d["obstacle"]["angle_deg"] = math.degrees(d["obstacle"].pop("angle_rad"))
        return d


def _pair(raw: Any, name: str) -> tuple[float, float]:
    if not isinstance(raw, (list, tuple)) or len(raw) != 2:
        raise ConfigError(f"{name} = {raw!r}: must be a list of 2 numbers")
    return (float(raw[0]), float(raw[1]))


def scenario_from_dict(raw: dict[str, Any]) -> Scenario:
    r = dict(raw)
    ob = dict(r.pop("obstacle"))
    obstacle = Ellipse(_pair(ob["centre"], "obstacle.centre"), _pair(ob["semi_axes"], "obstacle.semi_axes"),
                       math.radians(float(ob.get("angle_deg", 0.0))),
                       _pair(ob.get("velocity", [0.0, 0.0]), "obstacle.velocity"))
    cf_raw = dict(r.pop("cforce", {}) or {})
    cf_raw.setdefault("taper", False)  # the paper's field unless the scenario asks for the taper
    max_force = cf_raw.pop("max_force", None)
    cforce = build(CForceConfig, cf_raw, "cforce")
    if max_force is not None:
        cforce = dataclasses.replace(cforce, max_force_nm=(float(max_force),) * 3)
    methods = {str(k): dict(v or {}) for k, v in (r.pop("methods", {}) or {}).items()}
    for name, over in methods.items():
        build(CForceConfig, {**dataclasses.asdict(cforce), **over, "method": name,
                             "max_force_nm": list(cforce.max_force_nm)}, f"methods.{name}")
    mob = Mobility(**(r.pop("mobility", {}) or {}))
    sw_raw = dict(r.pop("sweep", {}) or {})
    if "update_periods_s" in sw_raw:
        sw_raw["update_periods_s"] = tuple(float(v) for v in sw_raw["update_periods_s"])
    sweep = Sweep(**sw_raw)
    return Scenario(name=str(r.pop("name")), start=_pair(r.pop("start"), "start"),
                    target=_pair(r.pop("target"), "target"), obstacle=obstacle,
                    update_period_s=float(r.pop("update_period_s")), mobility=mob,
                    limits_rad=_pair(r.pop("limits_rad", [1.0, 1.0]), "limits_rad"),
                    cforce=cforce, methods=methods, sweep=sweep, grid=int(r.pop("grid", 80)),
                    **{k: float(v) for k, v in r.items()})


def load_scenario(path: str | Path) -> Scenario:
    p = Path(path)
    try:
        return scenario_from_dict(yaml.safe_load(p.read_text(encoding="utf-8")))
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"{p}: bad scenario ({exc})") from None
