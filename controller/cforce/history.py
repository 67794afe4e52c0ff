"""The last two perception updates, so a derivative is taken over the snapshot interval, not the loop period."""

from __future__ import annotations

from controller.cobstacle import CObstacleSnapshot

from .base import snapshot_key


class SnapshotPair:
    """Current and previous snapshot; shifts only when a new snapshot (by seq/stamp) arrives."""

    def __init__(self) -> None:
        self.current: CObstacleSnapshot | None = None
        self.previous: CObstacleSnapshot | None = None

    def update(self, snapshot: CObstacleSnapshot) -> None:
        cur = self.current
        if cur is not None and (cur is snapshot or snapshot_key(cur) == snapshot_key(snapshot)):
            return
        same_grid = cur is not None and cur.occupied.shape == snapshot.occupied.shape
        self.previous = cur if same_grid and snapshot.stamp > cur.stamp else None  # type: ignore[union-attr]
        self.current = snapshot

    @property
    def dt(self) -> float:
        """Time between the two snapshots' captures; 0 when there is no usable previous one."""
        if self.current is None or self.previous is None:
            return 0.0
        return self.current.stamp - self.previous.stamp

    def reset(self) -> None:
        self.current = self.previous = None
