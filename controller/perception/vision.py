"""The service's side of perception: snapshots handed to the loop already prepared for the C-Force.

A C-Force's per-snapshot work (``cf.prepare(snapshot)``: the kernel grid layout, cluster labelling and COG
tracking for cog/rel, ~3.5 ms at 64^3) must not run in the loop. :class:`PreparingWorker` is the
perception worker with one change: after mapping a frame it runs the *current* C-Force's ``prepare`` on its
own thread and only then makes the snapshot visible to :meth:`latest` — so the loop's C-Force call finds the
work done and costs only the per-cycle scan. :class:`StaleAfter` gives lock-step sources (which have no
frame clock of their own) the worker's ``vision_stale(now)`` by snapshot age.
"""

from __future__ import annotations

import logging
from typing import Any

from controller.config import Config
from controller.perception.cobstacle import CObstacleSnapshot, Prepare, run_prepare
from controller.perception.fusion import FusedWorker
from controller.perception.worker import PerceptionWorker, QSource

log = logging.getLogger(__name__)


class PreparingWorker(PerceptionWorker):
    """``PerceptionWorker`` whose :meth:`latest` returns only snapshots ``prepare`` has been run on."""

    def __init__(self, cfg: Config, prepare: Prepare, *, session: Any = None, q_source: QSource | None = None,
                 **kw: Any) -> None:
        super().__init__(cfg, session=session, q_source=q_source, **kw)
        self._prepare = prepare
        self._ready: CObstacleSnapshot | None = None
        self.prepare_errors = 0

    def process(self, item: Any) -> CObstacleSnapshot | None:
        snap = super().process(item)
        if snap is not None:
            if not run_prepare(self._prepare, snap):
                self.prepare_errors += 1
            self._ready = snap  # the swap the loop sees, after the heavy work
        return snap

    def latest(self) -> CObstacleSnapshot | None:
        return self._ready


def service_worker(cfg: Config, service: Any, session: Any, *, publish_picture: bool = True,
                   **kw: Any) -> PreparingWorker | FusedWorker:
    """The worker for a running service: self-filter at the loop's estimated q, the service's C-Force
    (whatever it is at the time of the frame: ``service.cforce`` may be swapped) prepared on its thread.
    With more than one camera configured, one worker per camera fused per cell (controller/perception/fusion.py)."""

    def prepare(s: CObstacleSnapshot) -> None:
        service.cforce.prepare(s)

    if len(cfg.cameras) > 1:
        return FusedWorker(cfg, session=session, q_source=service.joint_state, q_at=service.joint_state_at,
                           publish_picture=publish_picture, prepare=prepare, **kw)

    return PreparingWorker(cfg, prepare, session=session, q_source=service.joint_state, q_at=service.joint_state_at,
                           publish_picture=publish_picture, **kw)


class StaleAfter:
    """A snapshot source plus ``vision_stale(now)``: no snapshot yet, or the newest older than ``seconds``."""

    def __init__(self, source: Any, seconds: float) -> None:
        self.source = source
        self.seconds = seconds

    def latest(self) -> CObstacleSnapshot | None:
        s: CObstacleSnapshot | None = self.source.latest()
        return s

    def vision_stale(self, now: float | None = None) -> bool:
        s = self.source.latest()
        return s is None or now is None or s.age(now) > self.seconds
