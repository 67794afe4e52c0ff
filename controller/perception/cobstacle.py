"""The C-obstacle snapshot: what perception hands the real-time loop (and what the C-space simulator fakes).

Immutable and swapped in by reference, so the loop reads the newest complete one without a lock.
Works for any C-space dimension N (3 for the arm, 2 for the paper's Fig. 7-8 simulator).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class BodyTrack:
    """One tracked dynamic body (world frame, m, m/s), estimated at the frame's capture time."""

    id: int
    position: tuple[float, float, float]
    """Filtered position of the body's point nearest the arm."""
    velocity: tuple[float, float, float]
    sigma_pos_m: float
    """1-sigma position uncertainty (sqrt of the largest position variance)."""
    sigma_vel_mps: float
    centroid: tuple[float, float, float]
    distance_m: float
    """Euclidean distance from the body's nearest measured point to the arm's surface."""
    nearest_link: int
    approach_mps: float | None
    """Closing speed along the separation direction (positive when closing); None (unknown) until seen twice and
    while its velocity is uncertain (``approach_sigma_mps``)."""
    pixels: int
    age: int
    """Frames since the track was born."""
    missed: int = 0
    """Consecutive frames it was not seen (coasting on its prediction when > 0)."""
    approach_sigma_mps: float | None = None
    """1-sigma of the velocity (per axis) as of its last measurement; None until seen twice. ``approach_mps`` is
    None while this exceeds ``perception.approach_sigma_max_mps``."""
    body_velocity: tuple[float, float, float] | None = None
    """The body's own velocity: per axis the median of the three point filters' (leading patch, fitted centre,
    centroid) where all three run, the centroid's where no centre is fitted, else ``velocity``. ``velocity`` is
    the leading patch's, which moves along the body when its nearest part changes — a standing forearm read
    0.1-0.7 m/s that way, this 0.00-0.02 (docs/perception.md "Body velocity"). None: not computed (tracks built
    elsewhere: use ``velocity``)."""


@dataclass(frozen=True)
class CObstacleSnapshot:
    occupied: NDArray[np.bool_]
    """Cells whose configuration collides (eq. 2), shape (G_1, ..., G_N), index order = joint order."""
    axes: tuple[NDArray[np.float64], ...]
    """Cell-centre joint values per axis (rad), len(axes[j]) == occupied.shape[j]."""
    stamp: float
    """Capture time of the data this was computed from, on the loop's clock (s)."""
    seq: int = 0
    occluded: NDArray[np.bool_] | None = None
    """Cells that may collide but are hidden ('grey areas') or on invalid pixels: reported, not obstacles."""
    min_distance_m: float | None = None
    """Estimated arm-obstacle distance at the configuration current when the frame was processed."""
    stats: Mapping[str, float] = field(default_factory=dict)
    # --- bodies (docs/perception.md "Bodies"). None = unknown (no tracker, no background, no arm state):
    # a consumer must treat None as "an obstacle may be anywhere", never as "far away".
    separation_m: float | None = None
    """Euclidean distance from the nearest tracked dynamic body to the arm's surface (m, >= 0); ``math.inf``
    when the tracker ran and saw no body; None when unknown."""
    approach_mps: float | None = None
    """That body's closing speed along the separation direction (m/s), positive when closing."""
    nearest_link: int | None = None
    """0-based link index nearest to that body."""
    bodies: int = 0
    """Number of tracked dynamic bodies; meaningful only when ``separation_m`` is not None."""
    static_distance_m: float | None = None
    """Nearest static (background / configured scene) obstacle point to the arm (m)."""
    dynamic_distance_m: float | None = None
    """Nearest non-static obstacle point to the arm (m); separation_m is the tracked version of this."""
    tracks: tuple[BodyTrack, ...] = ()
    """The tracked bodies at capture time, nearest first."""
    scene_status: tuple[str, ...] = ()
    """Reasons the static/dynamic split is degraded (e.g. 'no_background', 'background_changed'); empty: ok."""

    @property
    def ndim(self) -> int:
        return self.occupied.ndim

    @property
    def cell_size(self) -> NDArray[np.float64]:
        return np.array([float(a[1] - a[0]) if len(a) > 1 else 0.0 for a in self.axes])

    def age(self, now: float) -> float:
        return now - self.stamp

    def occupied_centres(self) -> NDArray[np.float64]:
        """(M, N) joint coordinates of the occupied cells."""
        idx = np.nonzero(self.occupied)
        return np.stack([self.axes[j][i] for j, i in enumerate(idx)], axis=1) if idx[0].size else \
            np.zeros((0, self.ndim))

    @classmethod
    def empty(cls, axes: tuple[NDArray[np.float64], ...], stamp: float = 0.0) -> CObstacleSnapshot:
        return cls(np.zeros(tuple(len(a) for a in axes), dtype=bool), axes, stamp)


def grid_axes(limits: NDArray[np.float64] | list[float], cells: int) -> tuple[NDArray[np.float64], ...]:
    """Cell centres of a regular grid of ``cells`` per axis over symmetric limits [-l, l]."""
    out = []
    for lim in np.asarray(limits, dtype=float):
        edges = np.linspace(-lim, lim, cells + 1)
        out.append(0.5 * (edges[:-1] + edges[1:]))
    return tuple(out)


#: the C-Force's per-snapshot work, run by perception before a snapshot is swapped in for the loop
Prepare = Callable[[CObstacleSnapshot], None]


def run_prepare(prepare: Prepare, snap: CObstacleSnapshot) -> bool:
    """``prepare(snap)``; False (logged) when it raised: the loop's own call would redo and report it, and a
    failing prepare must never stop perception."""
    try:
        prepare(snap)
    except Exception:  # noqa: BLE001
        logging.getLogger(__name__).exception("C-Force prepare failed")
        return False
    return True
