"""Build the configured C-Force."""

from __future__ import annotations

import controller.cforce.clusters as clusters
import controller.cforce.kernel as kernel
from controller.cforce.base import CForce, Limits, NoCForce
from controller.cforce.derivative import DerivativeCForce
from controller.cforce.distance import make_distance
from controller.cforce.mean_distance import MeanDistanceCForce
from controller.cforce.moving import ClusterCForce
from controller.cforce.static import StaticCForce
from controller.config.cforce import CForceConfig

METHODS = ("none", "rs", "cog", "rel", "md", "pd")


def ks_for_grid(cfg: CForceConfig, cells_per_axis: int | None, ndim: int = 3) -> float:
    """K_S for snapshots of ``cells_per_axis`` cells per axis: F_RS sums cells, so (with
    ``cfg.normalise_cells``) K_S is scaled by the cell volume relative to ``cfg.reference_grid``'s,
    (reference_grid / cells_per_axis)^ndim, and the force of one obstacle stays the same at any resolution."""
    if cells_per_axis is None or not cfg.normalise_cells:
        return cfg.ks
    return cfg.ks * (cfg.reference_grid / cells_per_axis) ** ndim


def make_cforce(cfg: CForceConfig, cells_per_axis: int | None = None, ndim: int = 3) -> CForce:
    """The C-Force of ``cfg.method``; works for any C-space dimension (the clamp uses the first N limits).

    ``cells_per_axis`` (the perception grid; None: K_S as given) normalises K_S, see :func:`ks_for_grid`.
    Compiles (or loads from cache) the kernels it needs here, at construction, not in the first loop cycle.
    """
    d = make_distance(cfg.distance_fn, cfg.shift_rad, cfg.d_min_rad, cfg.taper)
    lim = Limits(cfg.max_force_nm)
    ks = ks_for_grid(cfg, cells_per_axis, ndim)
    m = cfg.method
    if m == "none":
        return NoCForce()
    kernel.warm_up()
    if m in ("cog", "rel"):
        clusters.warm_up()
    if m == "rs":
        return StaticCForce(ks, cfg.radius_rad, d, lim)
    if m in ("cog", "rel"):
        return ClusterCForce(ks, cfg.k, cfg.radius_rad, d, lim, cfg.track_gate_rad, relative=(m == "rel"),
                             approach_only=cfg.approach_only)
    if m == "md":
        return MeanDistanceCForce(ks, cfg.k, cfg.radius_rad, d, lim, cfg.approach_only)
    if m == "pd":
        return DerivativeCForce(ks, cfg.k, cfg.radius_rad, d, lim, cfg.approach_only)
    raise ValueError(f"unknown C-Force method {m!r}: use one of {', '.join(METHODS)}")
