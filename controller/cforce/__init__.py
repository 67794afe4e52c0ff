"""Repulsive C-Forces (paper §III): F_RS and the moving-obstacle variants, behind one interface.

``make_cforce(cfg)`` returns a :class:`CForce`: call it every loop cycle as ``f_r = cf(snapshot, q, qd, t)``
(F_R per joint, zeros without a snapshot). See docs/cforce.md for the formulas and sign conventions.
"""

from .base import CForce, NoCForce, force_limits
from .clusters import ClusterSet, analyse, label_components
from .derivative import DerivativeCForce, pd_term
from .distance import DistanceSpec, make_distance
from .factory import METHODS, make_cforce
from .kernel import Grid, LocalStats, local_stats
from .mean_distance import MeanDistanceCForce, md_term, mean_direction, mean_distance
from .moving import ClusterCForce, cluster_term
from .neighbourhood import Neighbourhood, neighbourhood
from .static import StaticCForce, f_rs_from, repulsive_static

__all__ = [
    "METHODS", "CForce", "ClusterCForce", "ClusterSet", "DerivativeCForce", "DistanceSpec", "Grid", "LocalStats",
    "MeanDistanceCForce", "Neighbourhood", "local_stats",
    "NoCForce", "StaticCForce", "analyse", "cluster_term", "f_rs_from", "force_limits", "label_components",
    "make_cforce", "make_distance", "md_term", "mean_direction", "mean_distance", "neighbourhood", "pd_term",
    "repulsive_static",
]
