"""Repulsive C-Forces (paper §III): F_RS and the moving-obstacle variants, behind one interface.

``make_cforce(cfg)`` returns a :class:`CForce`: call it every loop cycle as ``f_r = cf(snapshot, q, qd, t)``
(F_R per joint, zeros without a snapshot). See docs/cforce.md for the formulas and sign conventions.
"""

from controller.cforce.base import CForce, NoCForce, force_limits
from controller.cforce.clusters import ClusterSet, analyse, label_components
from controller.cforce.derivative import DerivativeCForce, pd_term
from controller.cforce.distance import DistanceSpec, make_distance
from controller.cforce.factory import METHODS, make_cforce
from controller.cforce.kernel import Grid, LocalStats, local_stats
from controller.cforce.mean_distance import MeanDistanceCForce, md_term, mean_direction, mean_distance
from controller.cforce.moving import ClusterCForce, cluster_term
from controller.cforce.neighbourhood import Neighbourhood, neighbourhood
from controller.cforce.static import StaticCForce, f_rs_from, repulsive_static

__all__ = [
    "METHODS", "CForce", "ClusterCForce", "ClusterSet", "DerivativeCForce", "DistanceSpec", "Grid", "LocalStats",
    "MeanDistanceCForce", "Neighbourhood", "local_stats",
    "NoCForce", "StaticCForce", "analyse", "cluster_term", "f_rs_from", "force_limits", "label_components",
    "make_cforce", "make_distance", "md_term", "mean_direction", "mean_distance", "neighbourhood", "pd_term",
    "repulsive_static",
]
