"""Per-snapshot preparation, and the last two perception updates for derivatives over the snapshot interval."""

from __future__ import annotations

from controller.cforce.base import Limits, snapshot_key
from controller.cforce.distance import DistanceSpec
from controller.cforce.kernel import Grid
from controller.perception.cobstacle import CObstacleSnapshot


def same_update(g: Grid | None, s: CObstacleSnapshot) -> bool:
    """Same perception update (seq and stamp): history does not advance, though the content may be refreshed."""
    return g is not None and (g.snapshot is s or snapshot_key(g.snapshot) == snapshot_key(s))


class GridCache:
    """The kernel layout of the newest snapshot object, rebuilt only when another object arrives."""

    def __init__(self) -> None:
        self.grid: Grid | None = None

    def get(self, s: CObstacleSnapshot) -> Grid:
        g = self.grid
        if g is None or g.snapshot is not s:
            g = self.grid = Grid.of(s)
        return g

    def reset(self) -> None:
        self.grid = None


class SnapshotPair:
    """Current and previous snapshot (as kernel grids); shifts only when a new update (seq/stamp) arrives.

    A different object with the same seq and stamp replaces the current content without shifting history.
    Both are swapped as one tuple, so ``prepare`` on the perception thread and the loop's call never see a
    half-shifted pair.
    """

    def __init__(self) -> None:
        self._pair: tuple[Grid | None, Grid | None] = (None, None)

    @property
    def current(self) -> Grid | None:
        return self._pair[0]

    @property
    def previous(self) -> Grid | None:
        return self._pair[1]

    def update(self, snapshot: CObstacleSnapshot) -> Grid:
        cur, prev = self._pair
        if cur is not None and (cur.snapshot is snapshot or (prev is not None and prev.snapshot is snapshot)):
            # the second case: the loop still holds the snapshot the perception thread has just moved past
            # (prepare ran between the loop's latest() and its call); the newer pair serves it, history stays
            return cur
        new = Grid.of(snapshot)
        if same_update(cur, snapshot):
            self._pair = (new, prev)
            return new
        usable = cur is not None and cur.snapshot.occupied.shape == snapshot.occupied.shape \
            and snapshot.stamp > cur.snapshot.stamp
        self._pair = (new, cur if usable else None)
        return new

    def pair(self) -> tuple[Grid | None, Grid | None]:
        """(current, previous) read together."""
        return self._pair

    @property
    def dt(self) -> float:
        """Time between the two snapshots' captures; 0 when there is no usable previous one."""
        cur, prev = self._pair
        if cur is None or prev is None:
            return 0.0
        return cur.snapshot.stamp - prev.snapshot.stamp

    def reset(self) -> None:
        self._pair = (None, None)


class SnapshotRateCForce:
    """What MD and PD share: gains, and the newest and previous perception update with the time between them.

    Both compare the current snapshot with the previous one at the *current* q, so their extra term is an
    obstacle-motion rate over the snapshot interval, zero for a static obstacle and free of per-cycle kicks.
    """

    name = ""

    def __init__(self, ks: float, k: float, radius: float, d: DistanceSpec, limits: Limits,
                 approach_only: bool = False) -> None:
        self.ks, self.k, self.radius, self.d, self.limits = ks, k, radius, d, limits
        self.approach_only = approach_only
        self.history = SnapshotPair()

    def prepare(self, snapshot: CObstacleSnapshot) -> None:
        self.history.update(snapshot)

    def reset(self) -> None:
        self.history.reset()

    def updates(self, snapshot: CObstacleSnapshot) -> tuple[Grid, Grid | None, float]:
        """(current, previous or None, seconds between their stamps) after taking ``snapshot`` in."""
        self.history.update(snapshot)
        cur, prev = self.history.pair()  # one tuple: never a half-shifted pair
        assert cur is not None
        dt = 0.0 if prev is None else cur.snapshot.stamp - prev.snapshot.stamp
        return cur, prev, dt
