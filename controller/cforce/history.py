"""Per-snapshot preparation, and the last two perception updates for derivatives over the snapshot interval."""

from __future__ import annotations

from controller.cobstacle import CObstacleSnapshot

from .base import snapshot_key
from .kernel import Grid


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
    """

    def __init__(self) -> None:
        self.current: Grid | None = None
        self.previous: Grid | None = None

    def update(self, snapshot: CObstacleSnapshot) -> Grid:
        cur = self.current
        if cur is not None and cur.snapshot is snapshot:
            return cur
        new = Grid.of(snapshot)
        if same_update(cur, snapshot):
            self.current = new
            return new
        usable = cur is not None and cur.snapshot.occupied.shape == snapshot.occupied.shape \
            and snapshot.stamp > cur.snapshot.stamp
        self.previous = cur if usable else None
        self.current = new
        return new

    @property
    def dt(self) -> float:
        """Time between the two snapshots' captures; 0 when there is no usable previous one."""
        if self.current is None or self.previous is None:
            return 0.0
        return self.current.snapshot.stamp - self.previous.snapshot.stamp

    def reset(self) -> None:
        self.current = self.previous = None
