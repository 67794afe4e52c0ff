"""One depth frame -> one C-obstacle snapshot (paper eq. 2), using the precomputed per-link index.

Eq. 2 marks pose q when some pixel has M(q) >= O - eps. We compare the arm's *far* depth (a link that
straddles the obstacle surface counts) and split the result:

- occupied: the link's depth interval meets the slab [O - eps, O + obstacle_depth] that the seen obstacle
  is assumed to fill;
- occluded (grey): eq. 2 holds only because the link lies further behind the surface than that (or the
  pixel is unknown): hidden, possibly free. occupied | occluded is exactly eq. 2.

Per link l the poses are marked in a G^l array; a configuration collides if any of its links does, so the
G^3 grid is the OR of the three arrays broadcast.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.config.perception import CameraConfig, PerceptionConfig
from controller.perception.arm_depth import (
    ArmGeometry,
    arm_segments,
    cell_extent_m,
    link_margins_m,
    pose_reach_m,
    poses_in_view,
    render_arm,
)
from controller.perception.background import load_background_for
from controller.perception.bodies import BodyPerception, BodyResult
from controller.perception.camera_model import PinholeCamera
from controller.perception.cobstacle import CObstacleSnapshot
from controller.perception.obstacle_map import ObstacleMap, build_obstacle_map, disc_kernel, valid_mask
from controller.perception.precompute import ArmDepthIndex
from controller.perception.scan import min_distance_pixels, scan_tiles, thresholds, tile_bounds
from controller.perception.selffilter import PoseSlack, arm_pixels, ring_width_px

U8 = NDArray[np.uint8]
NEG = -(1 << 40)
_scan: Any = scan_tiles  # numba's Dispatcher stub does not carry the kernel's signature
_thresholds: Any = thresholds


@dataclass(frozen=True)
class LinkMarks:
    occ: tuple[U8, ...]
    grey: tuple[U8, ...]
    visited: int


@dataclass(frozen=True)
class FrameMarks:
    """One mapped frame before its snapshot: obstacle map, per-link marks, bodies, distances, start time."""
    om: ObstacleMap
    marks: LinkMarks
    body: BodyResult | None
    d_euc: float | None
    gap: float | None
    t0: float
    cpu: dict[str, float] = field(default_factory=dict)
    """Thread CPU (s) per stage (map: self-filter + obstacle map, eq2, bodies, distance) and its ``start``."""


class CObstacleMapper:
    """Stateless per frame; build once per (index, configuration) and call :meth:`update` per frame."""

    def __init__(self, index: ArmDepthIndex, geom: ArmGeometry, cam: PinholeCamera, perception: PerceptionConfig,
                 camera: CameraConfig) -> None:
        if (index.width, index.height, index.grid) != (cam.width, cam.height, geom.grid):
            raise ValueError("arm depth index does not match the camera image size or grid")
        self.index, self.geom, self.cam = index, geom, cam
        self.eps = perception.eps_m
        self.tau = perception.obstacle_depth_m
        self.fill_px = perception.invalid_fill_px
        self.self_pad = perception.self_filter_pad_m
        self.self_lag = perception.self_filter_lag_ms * 1e-3
        self._q_prev: tuple[float, NDArray[np.float64]] | None = None
        self.sigma = camera.noise_m
        self.unit = camera.depth_unit_m
        self.self_tol = 5.0 * camera.noise_m + 2.0 * camera.depth_unit_m
        self.max_range = camera.max_range_m
        self.grey_counts = perception.grey_policy == "occupied"
        # per link: eps widened by how far the link moves within one cell (cell-centre test covers the cell)
        self.cell_extent = cell_extent_m(geom.arm, geom.axes)
        self.eps_links = link_margins_m(geom, self.eps)
        # the margin disc at the nearest depth an obstacle point within eps_l of the arm can have, plus
        # sampling: a point of a capsule or of an obstacle is up to half a pixel diagonal from the nearest
        # pixel centre that sees it
        base_depth = float(cam.to_camera(np.array([*geom.arm.base, 0.0]))[2])
        # the arm lies in the z = 0 disc of radius reach around the base: its nearest depth is the base's
        # less reach times the optical axis' in-plane part, less the link radius
        in_plane = float(np.linalg.norm(cam.rotation[:2, 2]))
        self.near_depth = max(base_depth - float(geom.arm.reach) * in_plane - float(geom.model_radius.max()), 1e-3)
        # per link the same bound with the reach up to that link: link 1 stays within its own length of the
        # base, so its disc need not be sized for the tip's nearest depth (in an oblique view that oversized
        # disc reached the table below the base and marked every link-1 pose, i.e. all of C-space)
        reach_l = np.cumsum(np.asarray(geom.arm.lengths, dtype=float))
        self.near_links = tuple(max(base_depth - float(r) * in_plane - float(w), 1e-3)
                                for r, w in zip(reach_l, geom.model_radius, strict=True))
        radii = [(e * cam.fx / max(nd - e, 1e-3) + 1.5, e * cam.fy / max(nd - e, 1e-3) + 1.5)
                 for e, nd in zip(self.eps_links, self.near_links, strict=True)]
        self.margin_radii = tuple(radii)
        # incremental discs: link l's disc is link l-1's grown by the difference, one small erode more per link
        # instead of one large erode per link. On the pixel lattice disc(a) + disc(b + sqrt 2) covers
        # disc(a + b) (split p at the lattice point of p a/|p| truncated toward zero), so each step adds 1.5 px.
        steps = [disc_kernel(*radii[0])]
        for (ax, ay), (bx, by) in zip(radii[:-1], radii[1:], strict=True):
            steps.append(disc_kernel(max(bx - ax, 0.0) + 1.5, max(by - ay, 0.0) + 1.5))
        self.kernels = tuple(steps)
        self.margin_px = (sum(k.shape[1] // 2 for k in self.kernels), sum(k.shape[0] // 2 for k in self.kernels))
        self.ring_px = ring_width_px(self.self_pad, cam.fx, cam.fy, self.near_depth)
        self.rays = cam.ray_dirs().reshape(-1, 3)
        self.shape = tuple(len(a) for a in geom.axes)
        # cells the camera cannot see all of (the arm's capsules there, grown by the margin, leave the image):
        # its "free" there would be no observation, so they are grey; None when it covers the whole grid
        cover = poses_in_view(geom, cam, self.eps_links)
        self.uncovered: NDArray[np.bool_] | None = None if cover.all() else ~cover
        self._near0: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._renders: tuple[NDArray[np.float64], ...] | None = None
        # the stateful part (static scene, bodies, tracks): frames must come in capture order
        self.bodies: BodyPerception | None = None
        if perception.bodies:
            bg, problem = load_background_for(cam, perception, camera)
            self.bodies = BodyPerception(cam, geom.arm, perception, camera, bg, problem)

    # ------------------------------------------------------------------ steps (public for tests/bench)

    def arm_mask(self, depth_m: NDArray[np.floating], q: NDArray[np.float64]) -> NDArray[np.bool_]:
        """The pixels the arm at q explains (selffilter.arm_pixels)."""
        return self._arm(np.asarray(depth_m, dtype=np.float32), q)[0]

    def _arm(self, d: NDArray[np.float32], q: NDArray[np.float64],
             dq: NDArray[np.float64] | None = None) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
        near0, far0 = render_arm(self.cam, self.geom.arm, q)
        nearp, farp = render_arm(self.cam, self.geom.arm, q, self.self_pad) if self.self_pad > 0 else (near0, far0)
        self._near0 = (np.array(q, dtype=float), near0)  # reused by distance() for the same q
        self._renders = (self._near0[0], near0, nearp, farp)
        slack = None
        if dq is not None and self.self_pad > 0:
            reach = np.minimum(pose_reach_m(self.geom.arm, dq), self.self_pad)
            if float(reach.max()) > 0.0:
                slack = PoseSlack(self.rays.reshape(self.cam.height, self.cam.width, 3), self.cam.position,
                                  arm_segments(self.geom.arm, q), self.geom.arm.widths / 2.0, reach)
        own = arm_pixels(d, valid_mask(d, self.max_range), near0, far0, nearp, farp, sigma=self.sigma,
                         unit=self.unit, pad_m=self.self_pad, ring_px=self.ring_px, slack=slack)
        return own, far0 + self.self_tol

    def pose_uncertainty(self, q: NDArray[np.float64] | None, stamp: float) -> NDArray[np.float64] | None:
        """Each joint's uncertainty for the self-filter: |qdot| x ``perception.self_filter_lag_ms``, qdot from
        the q of this frame and the previous one (None: the first frame, a gap of more than 0.25 s, time going
        backwards, or no lag configured). Frames must come in capture order, as for the tracks."""
        prev, self._q_prev = self._q_prev, (None if q is None else (stamp, np.array(q, dtype=float)))
        if q is None or prev is None or self.self_lag <= 0.0:
            return None
        dt = stamp - prev[0]
        if not 0.0 < dt <= 0.25:
            return None
        return np.abs(np.asarray(q, dtype=float) - prev[1]) / dt * self.self_lag

    def obstacle_map(self, depth_m: NDArray[np.floating], q: NDArray[np.float64] | None,
                     dq: NDArray[np.float64] | None = None) -> ObstacleMap:
        """``dq``: each joint's uncertainty of q (:meth:`pose_uncertainty`; None = q is exact)."""
        d = np.asarray(depth_m, dtype=np.float32)
        if q is None:
            return build_obstacle_map(d, None, self.fill_px, self.kernels, self.max_range)
        own, back = self._arm(d, q, dq)
        return build_obstacle_map(d, own, self.fill_px, self.kernels, self.max_range, back)

    def thresholds(self, om: ObstacleMap) -> tuple[list[NDArray[np.int64]], list[NDArray[np.int64]]]:
        """Per link, integer eq. 2 thresholds per pixel in far counts from the *seen* obstacle map: far >= Tq
        (eq. 2), far - thick <= Uq (occupied). Unknown pixels are not in them: see :meth:`unknown_thresholds`."""
        tqs, uqs = [], []
        for link, o in enumerate(om.links):
            flat = np.ascontiguousarray(o, dtype=np.float32).reshape(-1)
            tq = np.empty(flat.shape[0], dtype=np.int64)
            uq = np.empty(flat.shape[0], dtype=np.int64)
            _thresholds(flat, self.eps_links[link], self.tau + float(self.cell_extent[link]), self.index.unit, tq, uq)
            tqs.append(tq)
            uqs.append(uq)
        return tqs, uqs

    def unknown_thresholds(self, om: ObstacleMap) -> list[tuple[NDArray[np.int64], NDArray[np.int64]] | None]:
        """Per link (None: no unknown pixel within its margin) the thresholds of a second scan that makes every
        pose covering an unknown pixel grey: there Tq = -1 (eq. 2 holds for any pose), elsewhere never; Uq
        never (the first scan already did the seen pixels). Unknown adds grey to a seen obstacle, never
        replaces it, and never makes a pose occupied: occupied is only what a camera *saw* (before, the seen
        Uq was kept at an unknown pixel, so every pose in front of a far seen surface next to a hole came out
        occupied, which a second camera's free view of those cells could not clear)."""
        out: list[tuple[NDArray[np.int64], NDArray[np.int64]] | None] = []
        for unk in om.link_unknown:
            if not unk.any():
                out.append(None)
                continue
            tq2 = np.where(unk.reshape(-1), np.int64(-1), np.int64(1 << 40))
            out.append((tq2, np.full(tq2.shape[0], NEG, dtype=np.int64)))
        return out

    def mark(self, tqs: list[NDArray[np.int64]], uqs: list[NDArray[np.int64]],
             start: tuple[U8, ...] | None = None,
             unknown: list[tuple[NDArray[np.int64], NDArray[np.int64]] | None] | None = None) -> LinkMarks:
        """Per link, the poses eq. 2 marks occupied / grey. ``start``: per-link occupancy arrays another camera
        already marked (same grid); they are continued **in place**, so its occupied poses are skipped and the
        result is the union (``fusion.map_jointly``). The grey arrays are this camera's own. ``unknown``
        (:meth:`unknown_thresholds`): per link a second scan over the poses left, for grey only."""
        ix = self.index
        occ: list[U8] = []
        grey: list[U8] = []
        decided = 0
        g = self.geom.grid
        for link, (li, tq, uq) in enumerate(zip(ix.links, tqs, uqs, strict=True)):
            tb = [np.empty(ix.tiles, dtype=np.int64) for _ in range(4)]
            tile_bounds(tq, uq, ix.width, ix.height, ix.tile, *tb)
            # a pose whose coarser link is occupied is occupied: pre-set it so the scan skips it (the previous
            # link's array already holds all coarser ones, so the last array is the final occupancy)
            if start is not None:
                o = start[link]
                if occ:
                    o |= np.repeat(occ[-1], g)
            else:
                o = np.repeat(occ[-1], g) if occ else np.zeros(li.poses, dtype=np.uint8)
            gr = np.zeros(li.poses, dtype=np.uint8)
            decided += _scan(li.eptr, li.epix, li.efar, li.ethick, li.gptr, li.gcfg, li.gcnt, li.gfmin, li.gfmax,
                             li.gnmin, li.gnmax, li.tmaxfar, li.tminfar, li.tminnear, li.tmaxnear, ix.tscale,
                             ix.tile, ix.width, tq, uq, *tb, o, gr)
            extra = unknown[link] if unknown is not None else None
            if extra is not None:  # the same arrays: occupied poses are skipped, the unknown pixels add grey only
                tq2, uq2 = extra
                tile_bounds(tq2, uq2, ix.width, ix.height, ix.tile, *tb)
                decided += _scan(li.eptr, li.epix, li.efar, li.ethick, li.gptr, li.gcfg, li.gcnt, li.gfmin,
                                 li.gfmax, li.gnmin, li.gnmax, li.tmaxfar, li.tminfar, li.tminnear, li.tmaxnear,
                                 ix.tscale, ix.tile, ix.width, tq2, uq2, *tb, o, gr)
            occ.append(o)
            grey.append(gr)
        return LinkMarks(tuple(occ), tuple(grey), decided)

    def grey_cells(self, per_link: tuple[U8, ...]) -> NDArray[np.bool_] | None:
        """The C-space grey of this camera's per-link grey marks plus the cells it does not cover; None when
        there is none (every cell seen occupied or free)."""
        marked = [link for link, g in enumerate(per_link) if g.view(np.bool_).any()]  # (bool any: SIMD, u8 not)
        grey = self.combine(per_link, marked) if marked else None
        if self.uncovered is not None:
            grey = self.uncovered.copy() if grey is None else grey | self.uncovered
        return grey

    def combine(self, per_link: tuple[U8, ...], links: Sequence[int] | None = None) -> NDArray[np.bool_]:
        """The C-space cells of per-link pose marks: a cell is marked if any link's pose in it is.
        ``links``: only these links have marks (the others are all zero and are skipped); default all."""
        g = self.geom.grid
        n = len(per_link)
        out: NDArray[np.bool_] | None = None
        for link in range(n) if links is None else links:
            a = per_link[link].view(np.bool_).reshape((g,) * (link + 1) + (1,) * (n - link - 1))
            if out is None:
                out = np.broadcast_to(a, self.shape).copy()  # a new array: the caller may modify it
            else:
                out |= a
        return np.zeros(self.shape, dtype=np.bool_) if out is None else out

    def distance(self, om: ObstacleMap, q: NDArray[np.float64] | None,
                 euclidean: bool = True) -> tuple[float | None, float | None]:
        """(Euclidean estimate, paper's min over pixels of O - M(q)) at q; None when nothing is seen."""
        if q is None:
            return None, None
        seen = om.seen.reshape(-1)
        d_euc = None
        if euclidean:
            segs = arm_segments(self.geom.arm, q)
            d = float(min_distance_pixels(seen, self.rays, self.cam.position, segs, self.geom.arm.widths / 2.0))
            d_euc = max(d, 0.0) if np.isfinite(d) else None
        cached = self._near0
        near = cached[1] if cached is not None and np.array_equal(cached[0], q) else render_arm(
            self.cam, self.geom.arm, q)[0]
        nf = near.reshape(-1)
        both = np.isfinite(nf) & np.isfinite(seen) & (seen > 0)
        gap = float(np.min(seen[both] - nf[both])) if both.any() else None
        return d_euc, gap

    def renders_at(self, q: NDArray[np.float64] | None
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None:
        """(near, padded near, padded far) of the arm from the last self-filter, if it was at ``q``: the pose
        monitor compares the same frame against the same renders (calibration.arm_agreement)."""
        r = self._renders
        if q is None or r is None or not np.array_equal(r[0], q):
            return None
        return r[1], r[2], r[3]

    def reset_tracks(self) -> None:
        """Forget the body tracks and the previous frame's q (after a synthetic warm-up frame, or a jump in the
        frame stream)."""
        self._q_prev = None
        if self.bodies is not None:
            self.bodies.tracker.reset()

    # ------------------------------------------------------------------ the frame

    def map_frame(self, depth_m: NDArray[np.floating], q: NDArray[np.float64] | None = None, *, stamp: float = 0.0,
                  start: tuple[U8, ...] | None = None) -> FrameMarks:
        """The per-frame work before a snapshot is assembled (``start``: see :meth:`mark`)."""
        t0 = time.perf_counter()
        c0 = time.thread_time()  # CPU per stage: meaningful on a loaded machine, where wall time is not
        if np.shape(depth_m) != (self.cam.height, self.cam.width):
            raise ValueError(f"depth frame is {np.shape(depth_m)}, the camera is {self.cam.height}x{self.cam.width}"
                             " (rows x columns)")
        om = self.obstacle_map(depth_m, q, self.pose_uncertainty(q, stamp))
        c1 = time.thread_time()
        tqs, uqs = self.thresholds(om)
        marks = self.mark(tqs, uqs, start, self.unknown_thresholds(om))
        c2 = time.thread_time()
        body = self.bodies.process(om.seen, q, stamp) if self.bodies is not None else None
        c3 = time.thread_time()
        d_euc, gap = self.distance(om, q, euclidean=body is None)
        if body is not None:  # the nearest of static and dynamic is the nearest seen point
            parts = [x for x in (body.static_distance_m, body.dynamic_distance_m) if x is not None]
            d_euc = min(parts) if parts else None
        cpu = {"start": c0, "map": c1 - c0, "eq2": c2 - c1, "bodies": c3 - c2, "distance": time.thread_time() - c3}
        return FrameMarks(om, marks, body, d_euc, gap, t0, cpu)

    def snapshot(self, fm: FrameMarks, occ: NDArray[np.bool_], occluded: NDArray[np.bool_] | None, stamp: float,
                 seq: int, stats: dict[str, float]) -> CObstacleSnapshot:
        """Assemble a snapshot from a mapped frame's body and distance fields and the given cells."""
        om, body = fm.om, fm.body
        stats = {**stats, "obstacle_pixels": float(om.obstacle_pixels), "self_pixels": float(om.self_pixels),
                 "unknown_pixels": float(om.unknown_pixels), "groups_decided": float(fm.marks.visited)}
        if fm.gap is not None:
            stats["depth_gap_m"] = fm.gap
        if body is None:
            return CObstacleSnapshot(occ, self.geom.axes, stamp, seq, occluded, fm.d_euc, stats)
        stats.update(body.stats)
        return CObstacleSnapshot(occ, self.geom.axes, stamp, seq, occluded, fm.d_euc, stats,
                                 separation_m=body.separation_m, approach_mps=body.approach_mps,
                                 nearest_link=body.nearest_link, bodies=len(body.tracks),
                                 static_distance_m=body.static_distance_m, dynamic_distance_m=body.dynamic_distance_m,
                                 tracks=body.tracks, scene_status=body.status)

    def update(self, depth_m: NDArray[np.floating], q: NDArray[np.float64] | None = None, *, stamp: float = 0.0,
               seq: int = 0) -> CObstacleSnapshot:
        fm = self.map_frame(depth_m, q, stamp=stamp)
        marks = fm.marks
        seen_occ = marks.occ[-1].reshape(self.shape).view(np.bool_)  # holds the coarser links (see mark)
        grey = self.grey_cells(marks.grey)
        has_grey = grey is not None
        occluded = np.greater(grey, seen_occ) if grey is not None else np.zeros_like(seen_occ)  # grey & ~seen
        # grey policy: what the C-Force acts on. "occupied" (default): grey cells count, so a hidden or
        # unknown region near q repels like a seen one; "ignore": the paper's behaviour, grey is reported only
        counts_grey = self.grey_counts and has_grey
        occ = seen_occ | occluded if counts_grey else seen_occ
        n_seen = np.count_nonzero(seen_occ)
        n_grey = np.count_nonzero(occluded) if has_grey else 0
        cpu = fm.cpu
        stats = {"update_ms": (time.perf_counter() - fm.t0) * 1e3, "cpu_ms": 1e3 * (time.thread_time() - cpu["start"]),
                 **{f"cpu_{k}_ms": 1e3 * v for k, v in cpu.items() if k != "start"},
                 # seen and occluded are disjoint: occupied is their sum under the "occupied" grey policy
                 "occupied_cells": float(n_seen + n_grey if counts_grey else n_seen),
                 "occluded_cells": float(n_grey), "seen_cells": float(n_seen)}
        return self.snapshot(fm, occ, occluded, stamp, seq, stats)
