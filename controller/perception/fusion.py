"""Two or more depth cameras: one C-obstacle from each camera's own map, fused per cell.

Each camera is mapped with its own precomputed index (its pose and intrinsics) by its own
:class:`~controller.perception.worker.PerceptionWorker`. Per cell of the C-space grid:

- **occupied** if any camera sees it occupied (an obstacle one camera sees is there, whatever the others
  cannot see);
- **grey** (occluded) only if *every* camera hides it: one camera's free view of a cell is a real
  observation of empty space, so a second camera shrinks the grey region behind every obstacle;
- **free** otherwise.

Only *fresh* cameras' views take part: a camera whose frames stopped (older than
``perception.stale_after_ms``) or whose self-filter residual says it was knocked (``pose_monitor``) is left
out, so losing one camera degrades the map to the others' views instead of blinding it; the fused map is
stale only when every camera is. What a camera whose frames *stopped* last saw occupied is not forgotten,
though (issue 20: a body only it saw is still there): its last seen occupancy is added to the fused map,
grown like the single-camera fallback (``controller.perception.growth``: at
``perception.fallback_human_speed_mps`` since its capture, at most ``fallback_growth_max_m``, stopping
``fallback_growth_clear_m`` short of the arm's cell box at the configuration when it went stale), until
its frames return — except in the cells a live camera *observes* free: neither occupied nor grey for it
(a camera's grey includes the cells it does not cover, ``CObstacleMapper.uncovered``). Such a view is of
now, and a stale one cannot overrule it (the body has moved); a cell a live camera sees occupied is occupied
already, and one that every live camera hides or does not cover keeps the memory. Its free views and
grey cells count no more (a cell it saw free may hold a body now). A knocked camera's map is wrong, not
old: it is dropped. The minimum distance is the smallest of the cameras'. Body fields (issue 12's tracker) are
taken from the camera reporting the nearest body, and are unknown (None) if any fresh camera does not
know them: unknown must never hide a body one camera cannot track.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.config import Config
from controller.control.arm_model import ArmModel
from controller.perception.bodies_msg import bodies_key, encode_bodies
from controller.perception.cobstacle import CObstacleSnapshot, Prepare, run_prepare
from controller.perception.growth import arm_cap_m, cspace_levers, dilate, growth_cells
from controller.perception.mapper import CObstacleMapper
from controller.perception.picture import encode_picture, picture_key
from controller.perception.precompute import ArmDepthIndex
from controller.perception.worker import PerceptionWorker, QAtSource, QSource

log = logging.getLogger(__name__)


def fuse(snaps: Sequence[CObstacleSnapshot], names: Sequence[str] = (),
         grey_counts: bool | None = None) -> CObstacleSnapshot:
    """The per-cell fusion of the module docstring (``snaps`` on the same grid, at least one).

    ``grey_counts``: whether ``occupied`` includes the grey cells (``perception.grey_policy: occupied``, the
    default); None infers it (every snapshot's grey cells inside its occupied ones). The fusion works on
    what each camera *saw* occupied (occupied minus grey) and on grey, and applies the policy afterwards."""
    if not snaps:
        raise ValueError("fuse needs at least one snapshot")
    t0 = time.perf_counter()
    first = snaps[0]
    greys = [s.occluded for s in snaps]
    # per camera: None = no grey array, False = an all-free grey array (the usual case: skip the grid work)
    gs = [g if g is not None and g.any() else None for g in greys]  # the non-empty grey arrays
    has = [g is not None for g in gs]
    if grey_counts is None:
        grey_counts = all(g is None or not (g & ~s.occupied).any() for s, g in zip(snaps, gs, strict=True))
    # for booleans a > b is a & ~b, in one pass and without a temporary
    seen = [np.greater(s.occupied, g) if g is not None else s.occupied for s, g in zip(snaps, gs, strict=True)]
    seen_f = seen[0]
    for a in seen[1:]:
        seen_f = seen_f | a
    grey: NDArray[np.bool_] | None
    if any(g is None for g in greys):  # a camera without grey information sees every cell as occupied or free
        grey = None
    elif not all(has):
        grey = next(g for g, h in zip(greys, has, strict=True) if not h)  # all False already (immutable, shared)
    else:
        marked = [g for g in gs if g is not None]  # every camera's (all has grey here)
        grey = np.greater(marked[0], seen_f)
        for g in marked[1:]:
            grey &= g
    counted = grey if grey is not None and all(has) else None  # the grey the fusion reports and may count
    n_seen = np.count_nonzero(seen_f)
    n_grey = np.count_nonzero(counted) if counted is not None else 0
    occ = seen_f | counted if (grey_counts and counted is not None) else seen_f
    dists = [s.min_distance_m for s in snaps if s.min_distance_m is not None]
    bodies = _bodies(snaps)
    stats: dict[str, float] = {
        # seen and grey are disjoint: occupied is their sum when grey counts
        "occupied_cells": float(n_seen + n_grey if grey_counts else n_seen),
        "occluded_cells": float(n_grey),
        "seen_cells": float(n_seen),
        "update_ms": sum(float(s.stats.get("update_ms", 0.0)) for s in snaps),
        "e2e_ms": max(float(s.stats.get("e2e_ms", math.nan)) for s in snaps),
        "pose_residual": max((float(s.stats.get("pose_residual", math.nan)) for s in snaps), default=math.nan),
        "cameras_fused": float(len(snaps)),
    }
    for name, s in zip(names, snaps, strict=False):
        for k in ("occupied_cells", "occluded_cells", "update_ms", "obstacle_pixels", "unknown_pixels"):
            if k in s.stats:
                stats[f"{name}.{k}"] = float(s.stats[k])
    stats["fuse_ms"] = (time.perf_counter() - t0) * 1e3
    stats["update_ms"] += stats["fuse_ms"]
    return dataclasses.replace(
        first, occupied=occ, occluded=grey, stamp=min(s.stamp for s in snaps),  # the oldest data in it
        seq=max(s.seq for s in snaps), min_distance_m=min(dists) if dists else None, stats=stats, **bodies)


JointFrame = tuple[NDArray[np.floating], NDArray[np.float64] | None, float, int]
"""(depth in metres, q for the self-filter or None, capture stamp, sequence number) of one camera."""


def map_jointly(mappers: Sequence[CObstacleMapper], frames: Sequence[JointFrame], names: Sequence[str] = (),
                grey_counts: bool = True) -> CObstacleSnapshot:
    """Map one frame per camera into **one** fused snapshot, the same cells as :func:`fuse` of their separate
    updates, for less than two separate mappings cost.

    What is shared: the per-link occupancy arrays. Each camera's scan continues the previous cameras' arrays
    in place, so a pose one camera already marked occupied is skipped by the next (as the mapper already
    skips, link to link, poses whose coarser link is occupied), and no per-camera C-space grids are built,
    counted and fused afterwards: one grid, counted once. Grey stays per camera and is intersected (grey
    only if every camera hides it, and not occupied by any), then ``grey_counts`` is applied. Every camera
    still does its own pixel work (self-filter, obstacle map, thresholds, bodies): nothing of that is the
    same for two poses of the camera. ``mappers`` on the same grid; ``frames`` in the same order."""
    if not mappers or len(mappers) != len(frames):
        raise ValueError("map_jointly needs one frame per mapper (and at least one)")
    t0 = time.perf_counter()
    start: tuple[NDArray[np.uint8], ...] | None = None
    mapped = []
    for m, (depth, q, stamp, _seq) in zip(mappers, frames, strict=True):
        fm = m.map_frame(depth, q, stamp=stamp, start=start)
        start = fm.marks.occ
        mapped.append(fm)
    m0 = mappers[0]
    assert start is not None
    seen = start[-1].reshape(m0.shape).view(np.bool_)
    greys = [m.grey_cells(fm.marks.grey) for m, fm in zip(mappers, mapped, strict=True)]
    present = [g for g in greys if g is not None]
    has_grey = len(present) == len(greys)
    if has_grey:
        grey = present[0]
        for g in present[1:]:
            grey &= g
        np.greater(grey, seen, out=grey)  # grey & ~seen (booleans), in place
        occ = seen | grey if grey_counts else seen
    else:  # some camera sees every cell as occupied or free: nothing is grey
        grey = np.zeros_like(seen)
        occ = seen
    stamp = min(f[2] for f in frames)  # the oldest data in it
    seq = max(f[3] for f in frames)
    n_seen = np.count_nonzero(seen)
    n_grey = np.count_nonzero(grey) if has_grey else 0
    stats: dict[str, float] = {"occupied_cells": float(n_seen + n_grey if grey_counts else n_seen),  # disjoint
                               "occluded_cells": float(n_grey), "seen_cells": float(n_seen),
                               "cameras_fused": float(len(mappers))}
    for name, fm in zip(names, mapped, strict=False):
        stats[f"{name}.obstacle_pixels"] = float(fm.om.obstacle_pixels)
        stats[f"{name}.unknown_pixels"] = float(fm.om.unknown_pixels)
        stats[f"{name}.groups_decided"] = float(fm.marks.visited)
    # per camera a snapshot that shares the fused cells (no copies): the body fields are fused as in fuse()
    snaps = [m.snapshot(fm, occ, grey, f[2], f[3], {}) for m, fm, f in zip(mappers, mapped, frames, strict=True)]
    dists = [s.min_distance_m for s in snaps if s.min_distance_m is not None]
    stats["update_ms"] = (time.perf_counter() - t0) * 1e3
    return dataclasses.replace(snaps[0], occupied=occ, occluded=grey, stamp=stamp, seq=seq,
                               min_distance_m=min(dists) if dists else None, stats=stats, **_bodies(snaps))


def _bodies(snaps: Sequence[CObstacleSnapshot]) -> dict[str, Any]:
    status = tuple(sorted({st for s in snaps for st in s.scene_status}))
    if any(s.separation_m is None for s in snaps):
        return {"separation_m": None, "approach_mps": None, "nearest_link": None, "bodies": 0,
                "static_distance_m": _min_known(s.static_distance_m for s in snaps),
                "dynamic_distance_m": _min_known(s.dynamic_distance_m for s in snaps), "tracks": (),
                "scene_status": status}
    near = min(snaps, key=lambda s: float(s.separation_m))  # type: ignore[arg-type]
    return {"separation_m": near.separation_m, "approach_mps": near.approach_mps, "nearest_link": near.nearest_link,
            "bodies": max(s.bodies for s in snaps), "static_distance_m": _min_known(s.static_distance_m for s in snaps),
            "dynamic_distance_m": _min_known(s.dynamic_distance_m for s in snaps), "tracks": near.tracks,
            "scene_status": status}


def _min_known(xs: Any) -> float | None:
    """The minimum, or None if any is unknown (an unknown distance may be the smallest)."""
    vals = list(xs)
    return None if not vals or any(v is None for v in vals) else float(min(vals))


class Remembered:
    """A stale camera's last seen occupancy and its growth (recomputed only when the cells change)."""

    def __init__(self, base: CObstacleSnapshot, seen: NDArray[np.bool_], cap_m: float) -> None:
        self.base, self.seen, self.cap_m = base, seen, cap_m
        self.growth_m = 0.0
        self._cells: tuple[int, ...] | None = None
        self._grown = seen

    def grown(self, delta_m: float, levers: NDArray[np.float64]) -> NDArray[np.bool_]:
        cells = growth_cells(delta_m, levers, self.base.cell_size)
        if cells != self._cells:
            self._cells = cells
            self._grown = dilate(self.seen, cells) if any(cells) else self.seen
        self.growth_m = delta_m
        return self._grown


class CameraMemory:
    """What cameras whose frames stopped last saw occupied, grown, added to the fused map (module docstring).

    One implementation for every fusing source: the service's :class:`FusedWorker` and the lock-step
    ``SimVision`` with several cameras, so a simulated camera dying tests what the service does."""

    def __init__(self, cfg: Config, q_source: QSource | None) -> None:
        self.cfg = cfg
        self._q_source = q_source
        self._levers = cspace_levers(ArmModel.from_config(cfg.robot))
        self._memory: dict[str, Remembered] = {}
        self.remembered: tuple[str, ...] = ()
        """Cameras whose last occupancy (grown) is in the newest fused snapshot."""

    @staticmethod
    def observed_free(live: Mapping[str, CObstacleSnapshot]) -> NDArray[np.bool_] | None:
        """Cells some live camera sees free: neither occupied nor grey (its grey holds what it does not
        cover). None: no live snapshot."""
        out: NDArray[np.bool_] | None = None
        for s in live.values():
            free = ~s.occupied if s.occluded is None else ~(s.occupied | s.occluded)
            out = free if out is None else out | free
        return out

    def apply(self, fused: CObstacleSnapshot, cameras: Sequence[tuple[str, CObstacleSnapshot | None, bool]],
              now: float, live: Mapping[str, CObstacleSnapshot] | None = None) -> CObstacleSnapshot:
        """``fused`` plus the grown last seen occupancy of every camera ``(name, last snapshot, forget)`` whose
        ``forget`` is False (its frames stopped); a camera with ``forget`` (fresh: it is in ``fused``; or knocked:
        its map is wrong) or without a snapshot is dropped from the memory. ``live``: the fused cameras'
        snapshots by name; the memory is left out of the cells they observe free (module docstring)."""
        pc = self.cfg.perception
        extra: NDArray[np.bool_] | None = None
        names, growth = [], 0.0
        for name, last, forget in cameras:
            if forget or last is None:
                self._memory.pop(name, None)
                continue
            m = self._memory.get(name)
            if m is None or m.base is not last:
                seen = last.occupied & ~last.occluded if last.occluded is not None else last.occupied
                q = self._q_source() if self._q_source is not None else None
                # no arm state: no growth at all (a map grown into the arm would give the C-Force no direction)
                cap = arm_cap_m(dataclasses.replace(last, occupied=seen), np.asarray(q, dtype=float), self._levers,
                                pc.fallback_growth_max_m, pc.fallback_growth_clear_m) if q is not None else 0.0
                m = self._memory[name] = Remembered(last, seen, cap)
            g = m.grown(min(pc.fallback_human_speed_mps * max(0.0, now - last.stamp), m.cap_m), self._levers)
            extra = g if extra is None else extra | g
            names.append(name)
            growth = max(growth, m.growth_m)
        self.remembered = tuple(names)
        if extra is None:
            return fused
        seen_free = self.observed_free(live) if live else None
        if seen_free is not None:  # a live camera's view of a cell it covers overrules the memory
            extra = extra & ~seen_free
        occ = fused.occupied | extra
        return dataclasses.replace(fused, occupied=occ, stats={
            **fused.stats, "occupied_cells": float(np.count_nonzero(occ)), "cameras_remembered": float(len(names)),
            "remembered_growth_m": growth})


class FusedWorker:
    """One :class:`PerceptionWorker` per configured camera, their snapshots fused on the workers' threads.

    The same face as a single worker (``start``/``stop``/``latest``/``vision_stale``/``frame_age``/``stats``/
    ``picture``/``warm_up``), so the service does not know how many cameras there are. ``prepare`` (the
    C-Force's per-snapshot work) runs on the fused snapshot before :meth:`latest` returns it."""

    def __init__(self, cfg: Config, *, session: Any = None, q_source: QSource | None = None,
                 q_at: QAtSource | None = None, clock: Callable[[], float] = time.monotonic,
                 publish_picture: bool = False, prepare: Prepare | None = None,
                 indexes: Mapping[str, ArmDepthIndex] | None = None) -> None:
        self.cfg = cfg
        self.clock = clock
        self.session = session
        self._prepare = prepare
        self._lock = threading.Lock()
        self.workers = [PerceptionWorker(cfg, session=session, q_source=q_source, q_at=q_at, clock=clock,
                                         index=(indexes or {}).get(c.name), camera=c, on_snapshot=self._on_snapshot)
                        for c in cfg.cameras]
        self.key = ", ".join(w.key for w in self.workers)
        self._snapshot: CObstacleSnapshot | None = None
        self._publish_picture = publish_picture
        self._pic_pub: Any = None
        self._bodies_pub: Any = None
        self._last_picture = -math.inf
        self.fusions = 0
        self.prepare_errors = 0
        self.used: tuple[str, ...] = ()
        """Cameras in the newest fused snapshot."""
        self.degraded_events: deque[tuple[float, tuple[str, ...]]] = deque(maxlen=32)
        self.memory = CameraMemory(cfg, q_source)  # cameras whose frames stopped: their last occupancy, grown
        self._fuse_ms: deque[float] = deque(maxlen=256)

    # ------------------------------------------------------------------ lifecycle

    def warm_up(self) -> float:
        return sum(w.warm_up() for w in self.workers)

    def start(self) -> None:
        if self.session is not None and self._publish_picture and self._pic_pub is None:
            import zenoh

            self._pic_pub = self.session.declare_publisher(
                picture_key(self.cfg.zenoh.robot), congestion_control=zenoh.CongestionControl.DROP, express=True)
            if any(w.mapper.bodies is not None for w in self.workers):
                # the per-camera workers publish nothing in fused mode: the fused bodies go out once, here
                self._bodies_pub = self.session.declare_publisher(
                    bodies_key(self.cfg.zenoh.robot), congestion_control=zenoh.CongestionControl.DROP, express=True)
        for w in self.workers:
            w.start()

    def stop(self) -> None:
        for w in self.workers:
            w.stop()
        for pub in (self._pic_pub, self._bodies_pub):
            if pub is not None:
                with contextlib.suppress(Exception):
                    pub.undeclare()
        self._pic_pub = self._bodies_pub = None

    def submit(self, frame: Any, camera: str | None = None) -> None:
        """Hand a frame to the worker of ``camera`` (default: the frame's own camera id, else the first)."""
        name = camera or getattr(frame, "camera", None)
        w = next((w for w in self.workers if w.camera.name == name), self.workers[0])
        w.submit(frame)

    # ------------------------------------------------------------------ fusion

    def _on_snapshot(self, _worker: PerceptionWorker, _snap: CObstacleSnapshot) -> None:
        with self._lock:  # two cameras' threads may finish together
            now = self.clock()
            fresh = [w for w in self.workers if w.latest() is not None and not w.vision_stale(now)]
            if not fresh:
                return  # nothing trustworthy: the previous fused snapshot ages into vision_stale
            names = tuple(w.camera.name for w in fresh)
            fused = fuse([w.latest() for w in fresh], names,  # type: ignore[misc]
                         grey_counts=self.cfg.perception.grey_policy == "occupied")
            fused = self.memory.apply(fused, [(w.camera.name, w.latest(), w in fresh or w.pose_monitor.untrusted)
                                              for w in self.workers], now,
                                      live={w.camera.name: w.latest() for w in fresh})  # type: ignore[misc]
            # a knocked camera is left out of the map but not out of the report
            resid = [w.pose_monitor.residual for w in self.workers if not math.isnan(w.pose_monitor.residual)]
            fused = dataclasses.replace(fused, stats={**fused.stats, "pose_residual": max(resid, default=math.nan),
                                                      "cameras_stale": float(len(self.workers) - len(fresh))})
            if names != self.used:
                self.degraded_events.append((now, names))
                if len(names) < len(self.workers):
                    log.warning("perception: fusing %s only (%s stale or moved)", ", ".join(names),
                                ", ".join(w.camera.name for w in self.workers if w not in fresh))
            self.used = names
            self._fuse_ms.append(float(fused.stats["fuse_ms"]))
            if self._prepare is not None and not run_prepare(self._prepare, fused):
                self.prepare_errors += 1
            self._snapshot = fused  # the swap the loop sees
            self.fusions += 1
            wall = time.time() - (now - fused.stamp)
            if self._pic_pub is not None and now - self._last_picture >= 1.0 / self.cfg.perception.monitor_rate_hz:
                self._last_picture = now
                self._pic_pub.put(encode_picture(fused, wall))
            if self._bodies_pub is not None:  # every fusion, like a single camera's every frame
                self._bodies_pub.put(encode_bodies(fused, wall, "+".join(names)))

    # ------------------------------------------------------------------ output

    @property
    def remembered(self) -> tuple[str, ...]:
        """Cameras whose last occupancy (grown) is in the newest fused snapshot."""
        return self.memory.remembered

    def latest(self) -> CObstacleSnapshot | None:
        return self._snapshot

    def frame_age(self, now: float | None = None) -> float | None:
        s = self._snapshot
        return None if s is None else (self.clock() if now is None else now) - s.stamp

    def vision_stale(self, now: float | None = None) -> bool:
        """Stale only when every camera is (or nothing was fused yet): one camera left keeps vision up."""
        return self._snapshot is None or all(w.vision_stale(now) for w in self.workers)

    def stats(self) -> dict[str, float]:
        now = self.clock()
        out: dict[str, float] = {"cameras": float(len(self.workers)), "fusions": float(self.fusions),
                                 "vision_stale": float(self.vision_stale(now))}
        fresh = 0
        for w in self.workers:
            ws = w.stats()
            stale = bool(ws.get("vision_stale", 1.0))
            fresh += not stale
            for k in ("frames_received", "frames_processed", "frames_rejected", "errors", "frame_age_ms",
                      "update_ms_p50", "update_ms_p99", "e2e_ms_p50", "pose_residual", "camera_moved", "vision_stale"):
                if k in ws:
                    out[f"{w.camera.name}.{k}"] = ws[k]
            for k in ("frames_received", "frames_processed", "frames_rejected", "errors"):
                out[k] = out.get(k, 0.0) + ws.get(k, 0.0)
        out["cameras_fresh"] = float(fresh)
        out["cameras_fused"] = float(len(self.used))
        if self._fuse_ms:
            out["fuse_ms_p50"] = float(np.percentile(np.asarray(self._fuse_ms), 50))
        s = self._snapshot
        if s is not None:
            out["frame_age_ms"] = 1e3 * (now - s.stamp)
            out["occupied_cells"] = float(s.stats.get("occupied_cells", 0.0))
            out["occluded_cells"] = float(s.stats.get("occluded_cells", 0.0))
            out["min_distance_m"] = float("nan") if s.min_distance_m is None else float(s.min_distance_m)
            out["pose_residual"] = float(s.stats.get("pose_residual", math.nan))
        return out

    def picture(self) -> bytes | None:
        s = self._snapshot
        return None if s is None else encode_picture(s, time.time() - (self.clock() - s.stamp))
