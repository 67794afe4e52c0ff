"""C-Force and variable-stiffness settings (paper §III-IV)."""

from __future__ import annotations

from dataclasses import dataclass

from controller.config.schema import ConfigError, spec


@dataclass(frozen=True)
class CForceConfig:
    """Defaults: the field the hand experiments showed to keep a hand clear (tapered, K_S 0.6, a clamp the PD
    cannot push through; docs/safety.md "Shipped defaults"); the paper's field is sim/experiments/paper.py."""

    method: str = spec("md", choices=["none", "rs", "cog", "rel", "md", "pd"])
    ks: float = spec(0.6, lo=0.0, hi=1e4, doc="K_S of F_RS (the paper: 0.02, untapered)")
    k: float = spec(0.5, lo=0.0, hi=1e4, doc="K of the moving-obstacle term")
    radius_rad: float = spec(0.35, lo=0.01, hi=3.0, unit="rad", doc="cells beyond this do not act")
    distance_fn: str = spec("linear", choices=["linear", "quadratic", "shifted"],
                            doc="d(): ||q-C||, ||q-C||^2, or ||q-C|| - shift_rad (grows near the boundary)")
    max_force_nm: tuple[float, ...] = spec([40.0, 20.0, 8.0], lo=0.0, hi=1000.0, length=3,
                                           doc="clamp on |F_R,j|")
    shift_rad: float = spec(0.05, lo=0.0, hi=1.0, unit="rad", doc="clearance subtracted by the shifted d()")
    taper: bool = spec(True, doc="scale each cell's K_S/d by (1 - r/radius_rad)^2: F_R rises from zero as "
                                  "cells enter the radius instead of in a step (paper: off)")
    d_min_rad: float = spec(0.01, lo=1e-6, hi=1.0, unit="rad", doc="floor of d(): finite force at contact")
    track_gate_rad: float = spec(0.5, lo=0.0, hi=10.0, unit="rad",
                                 doc="max COG jump matched as the same cluster between snapshots")
    approach_only: bool = spec(False, doc="moving-obstacle terms ignore receding obstacles (paper: signed)")
    normalise_cells: bool = spec(True, doc="scale K_S by the cell volume relative to reference_grid, so the "
                                           "force does not change with perception.grid")
    reference_grid: int = spec(32, lo=2, hi=1024, doc="grid (cells per axis over the joint limits) at which "
                                                      "K_S is taken as given")


@dataclass(frozen=True)
class StiffnessConfig:
    """Defaults: CF-VST over 30-100 % with K2 0.2 (the hand experiments' set-up; the paper's Table I rows pick
    their own policy and range, sim/experiments/paper.py)."""

    policy: str = spec("cf_vst", choices=["max", "min", "constant", "v_vst", "cf_vst", "combined"])
    constant_pct: float = spec(100.0, lo=1.0, hi=100.0, unit="%")
    min_pct: float = spec(30.0, lo=1.0, hi=100.0, unit="%")
    max_pct: float = spec(100.0, lo=1.0, hi=100.0, unit="%")
    k1: float = spec(1.0, lo=0.0, hi=1e6, doc="V-VST scale (bar rad/s)")
    k2: float = spec(0.2, lo=0.0, hi=1e6, doc="CF-VST scale (bar Nm; the paper's set-up: 1.0)")
    gamma: float = spec(0.5, lo=0.0, hi=1e6, doc="vision reliability weight of the combined policy")
    rise_limit_pct_per_s: float = spec(0.0, lo=0.0, hi=1e6, unit="%/s",
                                       doc="stiffening rate limit (0 = off); softening is never delayed")

    def validate(self) -> None:
        if self.min_pct > self.max_pct:
            raise ConfigError(f"min_pct = {self.min_pct}: must be <= max_pct = {self.max_pct}")
