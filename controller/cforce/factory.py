"""Build the configured C-Force."""

from __future__ import annotations

from controller.config.cforce import CForceConfig

from . import clusters, kernel
from .base import CForce, Limits, NoCForce
from .derivative import DerivativeCForce
from .distance import make_distance
from .mean_distance import MeanDistanceCForce
from .moving import ClusterCForce
from .static import StaticCForce

METHODS = ("none", "rs", "cog", "rel", "md", "pd")


def make_cforce(cfg: CForceConfig) -> CForce:
    """The C-Force of ``cfg.method``; works for any C-space dimension (the clamp uses the first N limits).

    Compiles (or loads from cache) the kernels it needs here, at construction, not in the first loop cycle.
    """
    d = make_distance(cfg.distance_fn, cfg.shift_rad, cfg.d_min_rad)
    lim = Limits(cfg.max_force_nm)
    m = cfg.method
    if m == "none":
        return NoCForce()
    kernel.warm_up()
    if m in ("cog", "rel"):
        clusters.warm_up()
    if m == "rs":
        return StaticCForce(cfg.ks, cfg.radius_rad, d, lim)
    if m in ("cog", "rel"):
        return ClusterCForce(cfg.ks, cfg.k, cfg.radius_rad, d, lim, cfg.track_gate_rad, relative=(m == "rel"),
                             approach_only=cfg.approach_only)
    if m == "md":
        return MeanDistanceCForce(cfg.ks, cfg.k, cfg.radius_rad, d, lim, cfg.approach_only)
    if m == "pd":
        return DerivativeCForce(cfg.ks, cfg.k, cfg.radius_rad, d, lim, cfg.approach_only)
    raise ValueError(f"unknown C-Force method {m!r}: use one of {', '.join(METHODS)}")
