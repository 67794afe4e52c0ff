"""The vision-lost map grown ahead of time, on its own thread, so the loop never dilates a C-space grid.

While vision is lost, :class:`~controller.safety.vision_fallback.VisionFallback` serves the last map
box-dilated in C-space by how far a person could have come since its capture. Growing it is a pass over the
whole grid (plus the C-Force's cluster analysis of the new map): at 32³ about 0.75 ms, at 64³ about 12 ms
(``benchmarks/`` figures in docs/control.md) — every ``REGROW_PERIOD_S`` while the growth increases, on the
loop thread: a 64³ grid overran the 1 kHz loop continuously while blind.

This worker grows the map one regrow period *ahead*: the growth in cells the loop will need next
(``now + REGROW_PERIOD_S``), with the C-Force prepared on it. The loop serves the worker's map only when it
is grown by exactly the cells the present needs — the same cells, so the same occupancy to the bit as if
the loop had grown it — and grows it itself otherwise (the first map at the loss, or a worker that fell
behind). Faster, never different.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from controller.perception.cobstacle import CObstacleSnapshot
from controller.perception.growth import dilate

log = logging.getLogger(__name__)
KEEP = 4  # grown maps kept per base (the candidates of the next regrow and the one being served)



@dataclass(frozen=True)
class Grown:
    base: CObstacleSnapshot
    cells: tuple[int, ...]
    snapshot: CObstacleSnapshot


def grow_snapshot(base: CObstacleSnapshot, cells: tuple[int, ...], seq: int) -> CObstacleSnapshot:
    """``base`` box-dilated by ``cells`` (the vision-lost map; stats ``occupied_cells`` of the grown map)."""
    occ = dilate(base.occupied, cells) if any(cells) else base.occupied
    stats = dict(base.stats)
    stats["occupied_cells"] = float(np.count_nonzero(occ))
    return CObstacleSnapshot(occ, base.axes, base.stamp, seq, base.occluded, None, stats)


class FallbackGrower:
    """One daemon thread; :meth:`request` is non-blocking (the newest request replaces an unserved one),
    :meth:`ready` returns the newest result. ``prepare`` (the C-Force's per-snapshot work) runs on it too;
    ``thread_setup`` (e.g. the helper priority below the loop) once at the thread's start."""

    def __init__(self, prepare: Callable[[CObstacleSnapshot], None] | None = None,
                 thread_setup: Callable[[], None] | None = None) -> None:
        self._prepare, self._setup = prepare, thread_setup
        self._cv = threading.Condition()
        self._want: tuple[CObstacleSnapshot, list[tuple[tuple[int, ...], int]]] | None = None
        self._ready: dict[tuple[int, ...], Grown] = {}  # of one base: the newest few, by their cells
        self._thread: threading.Thread | None = None
        self._stopped = False
        self._busy = False
        self.built = 0
        self.errors = 0

    def request(self, base: CObstacleSnapshot, wanted: list[tuple[tuple[int, ...], int]]) -> None:
        """Grow ``base`` by each ``(cells, seq)`` of ``wanted`` (the candidates for the next regrow)."""
        with self._cv:
            if self._stopped:
                return
            self._want = (base, list(wanted))
            if self._thread is None:  # not started by its owner: start it now (not from a real-time thread:
                self._start()         # a new thread's stack is faulted in under mlockall)
            self._cv.notify()

    def start(self) -> FallbackGrower:
        """Start the thread now, from an ordinary thread at set-up (not lazily from the loop)."""
        with self._cv:
            if self._thread is None and not self._stopped:
                self._start()
        return self

    def _start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="softarm-fallback-grow", daemon=True)
        self._thread.start()

    def ready(self, base: CObstacleSnapshot, cells: tuple[int, ...]) -> CObstacleSnapshot | None:
        """The map grown from ``base`` by exactly ``cells``, if the thread has it (else None)."""
        r = self._ready.get(cells)
        return r.snapshot if r is not None and r.base is base else None

    def forget(self) -> None:
        """Vision is back (or a new loss): drop what was grown for the old map."""
        with self._cv:
            self._want, self._ready = None, {}

    def stop(self) -> None:
        with self._cv:
            self._stopped = True
            self._want = None
            self._cv.notify()
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(timeout=1.0)

    def _run(self) -> None:
        if self._setup is not None:
            try:
                self._setup()
            except Exception:  # noqa: BLE001 - a refused priority must not stop the growth
                log.exception("fallback grower thread set-up failed")
        while True:
            with self._cv:
                while self._want is None and not self._stopped:
                    self._cv.wait()
                if self._stopped or self._want is None:
                    return
                base, wanted = self._want
                self._want, self._busy = None, True
            for cells, seq in wanted:
                if self.ready(base, cells) is not None:
                    continue
                try:
                    snap = grow_snapshot(base, cells, seq)
                    if self._prepare is not None:
                        self._prepare(snap)
                except Exception:  # noqa: BLE001 - the loop grows it itself then
                    self.errors += 1
                    log.exception("growing the remembered map failed")
                    continue
                # a new dict swapped in whole: the loop reads it without a lock
                kept = {c: g for c, g in self._ready.items() if g.base is base}
                kept[cells] = Grown(base, cells, snap)
                self._ready = dict(list(kept.items())[-KEEP:])
                self.built += 1
            with self._cv:
                self._busy = False
                self._cv.notify_all()

    def wait_idle(self, timeout: float) -> bool:
        """Block until nothing is requested or being grown (tests, shutdown); False on time-out."""
        with self._cv:
            return self._cv.wait_for(lambda: self._want is None and not self._busy, timeout)
