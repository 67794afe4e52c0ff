"""Static vs dynamic obstacle pixels, bodies and their tracks (docs/perception.md "Static scene and bodies").

Per frame, after the self-filter (the obstacle map's ``seen`` pixels):

1. static: a pixel within its band of the learned background, or of a configured box's depth, is static.
   Everything else is *dynamic* — including pixels where no static model is known, and pixels seen
   *behind* the static scene (something static has gone: until the operator re-learns, what shows there
   is treated as a body and the change is reported). An unknown obstacle is a body, never furniture.
2. bodies: 8-connected components (OpenCV) of the dynamic mask with at least ``perception.body_min_px``
   pixels; per body its back-projected centroid and the point nearest to the arm's capsules at q, which
   link, and the Euclidean distance.
3. tracks: a constant-velocity Kalman filter per body on its *leading patch* — the mean of its points within
   3 cm of its nearest distance to the arm (the centroid of the seen part moves at a fraction of the body's
   speed while it enters the view or the arm hides part of it; the single nearest point hops a pixel at a
   time) — state position + velocity, white
   acceleration noise ``track_accel_mps2``), gated by Mahalanobis distance (chi^2 3 dof, 99.9 %) and by
   ``track_gate_m``, greedy nearest-first assignment; a track unseen for more than ``track_max_missed``
   frames is dropped (until then it coasts: predicted, its uncertainty growing). Beside it each track runs two
   more such filters (:class:`PointFilter`), on the body's fitted centre and on its centroid. Approach speed is
   a filtered velocity along the unit vector to the axis of the nearest link, positive when closing — the
   median of the three filters' where the other two run (:func:`approach_speed`), else the patch's — taken from
   the centre of a sphere fitted to the body's leading part (an algebraic fit of its points within FIT_BAND_M
   of its nearest distance, refined by a robust geometric fit of its points within REFINE_RADIUS_M of its
   nearest point) where that fit is round and consistent with the measured distance, else from the nearest
   measured point. The camera sees only the side of a hand facing it: its nearest visible point is often on
   its rim, and the direction from there to the link was off by 15-35 degrees within ~10 cm of the arm.
   Everything is stamped with the frame's capture time.

The change monitor counts, per pixel, consecutive frames in which a known static pixel is seen missing
(behind it by more than its band); when ``body_min_px`` of them have been missing for
``background_change_s``, ``background_changed`` is reported; when over half the known static pixels
deviate at once, ``background_mismatch`` (camera moved or another scene).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import cv2
import numpy as np
from numba import njit
from numpy.typing import NDArray

from controller.config.perception import CameraConfig, PerceptionConfig
from controller.control.arm_model import ArmModel
from controller.perception.arm_depth import arm_segments
from controller.perception.background import Background, render_boxes
from controller.perception.camera_model import PinholeCamera
from controller.perception.cobstacle import BodyTrack
from controller.perception.scan import capsules_box, segment_dist2

F32 = NDArray[np.float32]
FloatArray = NDArray[np.float64]
CHI2_3_999 = 16.27
LEAD_BAND_M = 0.03
FIT_BAND_M = 0.06
HIDDEN_M = 0.04
REFINE_RADIUS_M = 0.08
REFINE_SCALE_M = 0.01
REFINE_ITERS = 8
CENTRE_SIGMA_M = 0.008
CENTROID_SIGMA_M = 0.01
POINT_MISSES = 2
HANDOVER_OVERLAP = 0.25


@njit(cache=True, nogil=True)
def nearest_per_label(labels: NDArray[np.int32], nlab: int, depth: NDArray[np.float32], rays: NDArray[np.float64],
                      pos: NDArray[np.float64], segs: NDArray[np.float64], radii: NDArray[np.float64],
                      dist: NDArray[np.float64], pix: NDArray[np.int64], link: NDArray[np.int64],
                      csum: NDArray[np.float64], cnt: NDArray[np.int64]) -> None:
    """Per label >= 1: smallest point-to-capsule-surface distance, its pixel and link; centroid sums."""
    for i in range(nlab):
        dist[i] = np.inf
        pix[i] = -1
        link[i] = -1
        cnt[i] = 0
        csum[i, 0] = 0.0
        csum[i, 1] = 0.0
        csum[i, 2] = 0.0
    n = segs.shape[0]
    lo, hi = capsules_box(segs, radii)
    for p in range(labels.shape[0]):
        lab = labels[p]
        if lab <= 0:
            continue
        d = np.float64(depth[p])
        if not (d > 0.0 and d < np.inf):
            continue
        x = pos[0] + rays[p, 0] * d
        y = pos[1] + rays[p, 1] * d
        z = pos[2] + rays[p, 2] * d
        csum[lab, 0] += x
        csum[lab, 1] += y
        csum[lab, 2] += z
        cnt[lab] += 1
        # the distance to the arm's bounding box bounds the distance to its surface from below
        bx = max(lo[0] - x, 0.0, x - hi[0])
        by = max(lo[1] - y, 0.0, y - hi[1])
        bz = max(lo[2] - z, 0.0, z - hi[2])
        best = dist[lab]
        if best > 0.0 and best < np.inf and bx * bx + by * by + bz * bz >= best * best:
            continue
        for k in range(n):
            dd = math.sqrt(segment_dist2(x, y, z, segs, k)) - radii[k]
            if dd < dist[lab]:
                dist[lab] = dd
                pix[lab] = p
                link[lab] = k


@njit(cache=True, nogil=True)
def leading_patch(labels: NDArray[np.int32], depth: NDArray[np.float32], rays: NDArray[np.float64],
                  pos: NDArray[np.float64], segs: NDArray[np.float64], radii: NDArray[np.float64],
                  dmin: NDArray[np.float64], band: float, psum: NDArray[np.float64], pcnt: NDArray[np.int64],
                  fit_band: float, fit: NDArray[np.float64]) -> None:
    """Per label: sum and count of its points within ``band`` of its smallest distance to the arm (the
    leading patch: its mean moves with the body without the pixel-to-pixel hops of the single nearest point),
    and, over its points within ``fit_band``, the sums of an algebraic sphere fit (:func:`fit_sphere`),
    relative to the camera centre ``pos``: fit[l] = [sum u u^T (6: xx xy xz yy yz zz), sum |u|^2 u (3),
    sum |u|^2, count, sum u (3)]."""
    for i in range(psum.shape[0]):
        psum[i, 0] = 0.0
        psum[i, 1] = 0.0
        psum[i, 2] = 0.0
        pcnt[i] = 0
        for j in range(fit.shape[1]):
            fit[i, j] = 0.0
    n = segs.shape[0]
    lo, hi = capsules_box(segs, radii)
    wide = max(band, fit_band)
    for p in range(labels.shape[0]):
        lab = labels[p]
        if lab <= 0:
            continue
        d = np.float64(depth[p])
        if not (d > 0.0 and d < np.inf):
            continue
        ux = rays[p, 0] * d
        uy = rays[p, 1] * d
        uz = rays[p, 2] * d
        x = pos[0] + ux
        y = pos[1] + uy
        z = pos[2] + uz
        # the distance to the arm's bounding box bounds the distance to its surface from below: most of a
        # large body (the table, with no background) is far outside both bands
        bx = max(lo[0] - x, 0.0, x - hi[0])
        by = max(lo[1] - y, 0.0, y - hi[1])
        bz = max(lo[2] - z, 0.0, z - hi[2])
        lim = dmin[lab] + wide
        if lim >= 0.0 and bx * bx + by * by + bz * bz > lim * lim:
            continue
        best = np.inf
        for k in range(n):
            best = min(best, math.sqrt(segment_dist2(x, y, z, segs, k)) - radii[k])
        if best <= dmin[lab] + band:
            psum[lab, 0] += x
            psum[lab, 1] += y
            psum[lab, 2] += z
            pcnt[lab] += 1
        if best <= dmin[lab] + fit_band:
            r2 = ux * ux + uy * uy + uz * uz
            fit[lab, 0] += ux * ux
            fit[lab, 1] += ux * uy
            fit[lab, 2] += ux * uz
            fit[lab, 3] += uy * uy
            fit[lab, 4] += uy * uz
            fit[lab, 5] += uz * uz
            fit[lab, 6] += r2 * ux
            fit[lab, 7] += r2 * uy
            fit[lab, 8] += r2 * uz
            fit[lab, 9] += r2
            fit[lab, 10] += 1.0
            fit[lab, 11] += ux
            fit[lab, 12] += uy
            fit[lab, 13] += uz


@njit(cache=True, nogil=True)
def label_overlap(labels: NDArray[np.int32], prev: NDArray[np.int32], out: NDArray[np.int64]) -> None:
    """out[a, b] = pixels labelled a (>= 1) in this frame and b (>= 1) in the previous one (same camera, same
    pixel grid): how much each body's silhouette covers each of last frame's."""
    out[:, :] = 0
    for p in range(labels.shape[0]):
        a = labels[p]
        b = prev[p]
        if a > 0 and b > 0:
            out[a, b] += 1


@njit(cache=True, nogil=True)
def split_static(seen: NDArray[np.float32], bg: NDArray[np.float32], band: NDArray[np.float32],
                 boxes: NDArray[np.float32], box_band: float, rays: NDArray[np.float64], pos: NDArray[np.float64],
                 segs: NDArray[np.float64], radii: NDArray[np.float64], dyn: NDArray[np.uint8],
                 missing: NDArray[np.uint8], out: NDArray[np.float64]) -> None:
    """One pass over the obstacle pixels: static (within its band of the background, where known, or of a
    configured box), dynamic (everything else, into ``dyn``), seen behind the static scene (``missing``), and
    the nearest static / dynamic point's distance to the capsules. ``bg`` 0 = unknown, ``boxes`` inf = none.
    out = [static distance, dynamic distance, static count, dynamic count, known static pixels, deviating]."""
    n = segs.shape[0]
    lo, hi = capsules_box(segs, radii)
    best_s, best_d = np.inf, np.inf
    ns = nd = known = dev = 0
    for p in range(seen.shape[0]):
        dyn[p] = 0
        missing[p] = 0
        d = np.float64(seen[p])
        if not (d > 0.0 and d < np.inf):
            continue
        is_static = False
        gone = False
        b = np.float64(bg[p])
        if b > 0.0:
            known += 1
            if abs(d - b) <= band[p]:
                is_static = True
            else:
                dev += 1
                if d > b + band[p]:
                    gone = True
        x = np.float64(boxes[p])
        if x < np.inf:
            if b <= 0.0:
                known += 1
            if abs(d - x) <= box_band:
                is_static = True
            elif b <= 0.0:
                dev += 1
                if d > x + box_band:
                    gone = True
        if is_static:
            ns += 1
            best = best_s
        else:
            nd += 1
            dyn[p] = 1
            if gone:
                missing[p] = 1
            best = best_d
        px = pos[0] + rays[p, 0] * d
        py = pos[1] + rays[p, 1] * d
        pz = pos[2] + rays[p, 2] * d
        bx = max(lo[0] - px, 0.0, px - hi[0])
        by = max(lo[1] - py, 0.0, py - hi[1])
        bz = max(lo[2] - pz, 0.0, pz - hi[2])
        if best > 0.0 and best < np.inf and bx * bx + by * by + bz * bz >= best * best:
            continue
        for k in range(n):
            ax, ay, az = segs[k, 0, 0], segs[k, 0, 1], segs[k, 0, 2]
            wx, wy, wz = segs[k, 1, 0] - ax, segs[k, 1, 1] - ay, segs[k, 1, 2] - az
            ww = max(wx * wx + wy * wy + wz * wz, 1e-18)
            qx, qy, qz = px - ax, py - ay, pz - az
            t = min(max((qx * wx + qy * wy + qz * wz) / ww, 0.0), 1.0)
            dx, dy, dz = qx - t * wx, qy - t * wy, qz - t * wz
            dd = math.sqrt(dx * dx + dy * dy + dz * dz) - radii[k]
            if dd < best:
                best = dd
        if is_static:
            best_s = best
        else:
            best_d = best
    out[0] = best_s
    out[1] = best_d
    out[2] = ns
    out[3] = nd
    out[4] = known
    out[5] = dev


@njit(cache=True, nogil=True)
def solve_spd(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """x with a x = b for a small symmetric positive definite ``a`` (Cholesky; numba's own solve needs scipy)."""
    n = a.shape[0]
    low = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = a[i, j]
            for k in range(j):
                s -= low[i, k] * low[j, k]
            if i == j:
                low[i, i] = math.sqrt(max(s, 1e-30))
            else:
                low[i, j] = s / low[j, j]
    y = np.zeros(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= low[i, k] * y[k]
        y[i] = s / low[i, i]
    x = np.zeros(n)
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= low[k, i] * x[k]
        x[i] = s / low[i, i]
    return x


@njit(cache=True, nogil=True)
def refine_sphere(labels: NDArray[np.int32], lab: int, width: int, win: NDArray[np.int64], depth: NDArray[np.float32],
                  rays: NDArray[np.float64], pos: NDArray[np.float64], anchor: NDArray[np.float64], radius: float,
                  c0: NDArray[np.float64], r0: float, scale: float, iters: int, out: NDArray[np.float64]) -> None:
    """Robust geometric sphere fit to the points of label ``lab`` within ``radius`` of ``anchor`` (pixel window
    ``win`` = [row0, row1, col0, col1) bounds them): Gauss-Newton on the residual |p - c| - r with Tukey biweight
    weights of scale ``scale``, from (c0, r0), so that points off the sphere (a forearm behind a hand, a stray
    edge pixel) get no weight. out = [cx, cy, cz, r, points with weight, points within ``radius``]."""
    cap = (win[1] - win[0]) * (win[3] - win[2])
    pts = np.empty((max(cap, 1), 3))
    n = 0
    r2 = radius * radius
    for row in range(win[0], win[1]):
        for col in range(win[2], win[3]):
            p = row * width + col
            d = np.float64(depth[p])
            if labels[p] != lab or not (d > 0.0 and d < np.inf):
                continue
            for j in range(3):
                pts[n, j] = pos[j] + rays[p, j] * d
            if (pts[n, 0] - anchor[0]) ** 2 + (pts[n, 1] - anchor[1]) ** 2 + (pts[n, 2] - anchor[2]) ** 2 <= r2:
                n += 1
    cx, cy, cz, r = c0[0], c0[1], c0[2], r0
    a = np.zeros((4, 4))
    b = np.zeros(4)
    jj = np.zeros(4)
    used = 0
    for _it in range(iters):
        a[:, :] = 0.0
        b[:] = 0.0
        used = 0
        for i in range(n):
            dx, dy, dz = pts[i, 0] - cx, pts[i, 1] - cy, pts[i, 2] - cz
            dd = math.sqrt(dx * dx + dy * dy + dz * dz)
            e = dd - r
            t = e / scale
            if dd < 1e-9 or abs(t) >= 1.0:
                continue
            w = (1.0 - t * t) ** 2
            jj[0], jj[1], jj[2], jj[3] = -dx / dd, -dy / dd, -dz / dd, -1.0
            for u in range(4):
                b[u] += w * jj[u] * e
                for v in range(4):
                    a[u, v] += w * jj[u] * jj[v]
            used += 1
        if used < 4:
            break
        for u in range(4):
            a[u, u] += 1e-9
        step = solve_spd(a, b)
        cx -= step[0]
        cy -= step[1]
        cz -= step[2]
        r -= step[3]
    out[0], out[1], out[2], out[3] = cx, cy, cz, r
    out[4] = used
    out[5] = n


def fit_sphere(fit: FloatArray, noise_m: float, rmin: float = 0.015,
               rmax: float = 0.15) -> tuple[FloatArray, float] | None:
    """Algebraic least-squares sphere through a patch's points, from the sums of :func:`leading_patch`
    (coordinates relative to the camera centre; so is the returned centre); None when the patch does not
    look like part of a round surface (fewer than 12 points, flat within 2 sigma of the depth noise, or a
    radius outside [rmin, rmax]).

    Why: the camera sees the side of a hand that faces it, so its nearest *visible* point to a link is often
    on its rim, not where it is really nearest, and the direction from there to the link's axis is off by
    15-35 degrees at a few cm (measured, ``softarm bench bodies``). The centre of the leading part, found
    from its visible cap, gives the direction the separation closes along. In centred coordinates
    q = p - mean the fit is c = (2 S)^-1 sum |q|^2 q, r^2 = mean |q|^2 + |c|^2, S = sum q q^T."""
    n = float(fit[10])
    if n < 12:
        return None
    m = fit[11:14] / n
    pp = np.array([[fit[0], fit[1], fit[2]], [fit[1], fit[3], fit[4]], [fit[2], fit[4], fit[5]]])
    t = fit[6:9]
    r_ = float(fit[9])
    sq = pp - n * np.outer(m, m)
    mm = float(m @ m)
    rhs = t - m * r_ - 2.0 * (pp @ m) + 2.0 * n * mm * m
    w = np.linalg.eigvalsh(sq / n)
    if w[0] < 4.0 * noise_m ** 2:  # flat within the noise (or a line): no curvature to fit
        return None
    try:
        c = np.linalg.solve(2.0 * sq, rhs)
    except np.linalg.LinAlgError:
        return None
    rad2 = r_ / n - mm + float(c @ c)
    if not rad2 > 0:
        return None
    rad = math.sqrt(rad2)
    if not rmin <= rad <= rmax:
        return None
    return m + c, rad


def capsule_nearest(point: FloatArray, segs: FloatArray, radii: FloatArray) -> tuple[float, int, FloatArray]:
    """(surface distance, link, nearest point on that link's axis) of one point to the arm's capsules."""
    best, bl, bp = math.inf, -1, point
    for k in range(segs.shape[0]):
        a, b = segs[k, 0], segs[k, 1]
        w = b - a
        s = float(np.clip(np.dot(point - a, w) / max(float(np.dot(w, w)), 1e-18), 0.0, 1.0))
        c = a + s * w
        d = float(np.linalg.norm(point - c)) - float(radii[k])
        if d < best:
            best, bl, bp = d, k, c
    return best, bl, bp


def closing_speed(point: FloatArray, vel: FloatArray, segs: FloatArray, radii: FloatArray) -> float | None:
    """Speed at which ``point`` moving at ``vel`` closes on the arm: along the unit vector to the nearest
    capsule's axis (positive when closing); None when the point is on an axis."""
    _d, _k, axis_pt = capsule_nearest(point, segs, radii)
    u = axis_pt - point
    nu = float(np.linalg.norm(u))
    return float(vel @ u) / nu if nu > 1e-9 else None


def cv_predict(pos: FloatArray, vel: FloatArray, p: FloatArray, dt: float,
               a2: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Constant-velocity prediction over ``dt`` with white acceleration noise of variance ``a2``; ``p`` is the
    (pp, pv, vv) covariance every axis shares (isotropic noise and start)."""
    pp, pv, vv = p
    q = np.array([pp + 2 * dt * pv + dt * dt * vv + a2 * dt ** 4 / 4, pv + dt * vv + a2 * dt ** 3 / 2,
                  vv + a2 * dt * dt])
    return pos + dt * vel, vel, q


def cv_update(x: FloatArray, v: FloatArray, p: FloatArray, z: FloatArray,
              r2: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Kalman update of a predicted (x, v, p) with a position measurement ``z`` of variance ``r2`` per axis."""
    s_ = p[0] + r2
    k1, k2 = p[0] / s_, p[1] / s_
    y = z - x
    return x + k1 * y, v + k2 * y, np.array([(1 - k1) * p[0], (1 - k1) * p[1], p[2] - k2 * p[1]])


def approach_speed(t: _Track, ref: FloatArray, segs: FloatArray, radii: FloatArray,
                   sigma_max: float = math.inf) -> float | None:
    """A track's closing speed from ``ref`` toward the capsules ``segs``: None until it was seen twice, and
    while its velocity's sigma as of its last measurement exceeds ``sigma_max`` (a young track: unknown, so
    that the consumers use their conservative speed rather than an estimate from two or three frames); the
    median of three velocity estimates that fail in different ways where the centre's and the centroid's
    filters run (3 or more measurements each, the centre's taken this frame) — the leading patch's (slides
    along the body as its nearest part changes), the fitted centre's (a fit pulled off by the arm's shadow), the
    centroid's (moves with the outline while the body enters the view or is hidden) — else the patch's."""
    if t.hits < 2 or t.vv_seen > sigma_max * sigma_max:
        return None
    a = closing_speed(ref, t.vel, segs, radii)
    if a is None or not (t.centre_f.current and t.centroid_f.hits >= 3):
        return a
    b = closing_speed(ref, t.centre_f.vel, segs, radii)
    c = closing_speed(ref, t.centroid_f.vel, segs, radii)
    return a if b is None or c is None else sorted((a, b, c))[1]  # (np.median costs 50 us here)


def body_velocity(t: _Track) -> FloatArray:
    """The body's velocity: per axis the median of the leading patch's, the fitted centre's and the centroid's
    filters where the other two run (each fails in its own way, see :func:`approach_speed`); where no centre is
    fitted (a forearm is no sphere) the centroid's once it runs — the patch slides along a body whose nearest
    part changes as the arm moves, the whole silhouette's centroid does not; else the patch's."""
    if t.centroid_f.hits < 3 or t.centroid_f.misses:
        return t.vel
    if not t.centre_f.current:
        return t.centroid_f.vel
    return np.median(np.stack((t.vel, t.centre_f.vel, t.centroid_f.vel)), axis=0)


def greedy(cands: Iterable[tuple[float, int, int]], used_t: set[int], used_m: set[int]) -> Iterator[tuple[int, int]]:
    """Greedy assignment: of the candidate (cost, track, measurement) triples, cheapest first, the pairs whose
    track and measurement are both still free (``used_t`` / ``used_m`` take them as they are yielded)."""
    for _c, ti, mi in sorted(cands):
        if ti in used_t or mi in used_m:
            continue
        used_t.add(ti)
        used_m.add(mi)
        yield ti, mi


@dataclass
class PointFilter:
    """A constant-velocity filter on one more point of a body (its fitted centre, its centroid), beside the
    track's own on the leading patch: a measurement outside its chi^2 gate (99.9 %) is skipped as an outlier
    (a fit that jumped, a centroid that moved with the outline), and after POINT_MISSES skipped or absent
    measurements in a row the filter restarts at the next one, with the track's velocity and its variance."""

    pos: FloatArray = field(default_factory=lambda: np.zeros(3))
    vel: FloatArray = field(default_factory=lambda: np.zeros(3))
    p: FloatArray = field(default_factory=lambda: np.zeros(3))
    stamp: float = 0.0
    hits: int = 0
    """Measurements taken since it (re)started (0: not running)."""
    misses: int = 0
    """Frames in a row without a measurement taken."""

    def step(self, z: FloatArray | None, stamp: float, a2: float, r2: float, vel0: FloatArray, vv0: float) -> None:
        if self.hits:
            x, v, p = cv_predict(self.pos, self.vel, self.p, max(stamp - self.stamp, 0.0), a2)
            self.pos, self.p, self.stamp = x, p, stamp
            if z is not None:
                y = z - x
                if float(y @ y) / (p[0] + r2) <= CHI2_3_999:
                    self.pos, self.vel, self.p = cv_update(x, v, p, z, r2)
                    self.hits += 1
                    self.misses = 0
                    return
            self.misses += 1
            if self.misses <= POINT_MISSES or z is None:
                if self.misses > POINT_MISSES:
                    self.hits = 0
                return
        if z is not None:
            self.pos, self.vel, self.p, self.stamp = z.copy(), vel0.copy(), np.array([r2, 0.0, vv0]), stamp
            self.hits, self.misses = 1, 0

    @property
    def current(self) -> bool:
        """Running for 3 or more measurements, the last one this frame."""
        return self.hits >= 3 and self.misses == 0


@dataclass
class _Track:
    id: int
    pos: FloatArray  # (3,) filtered point nearest to the arm
    vel: FloatArray  # (3,)
    p: FloatArray
    """(pp, pv, vv): the covariance of every axis (isotropic noise and start: the axes share it)."""
    stamp: float
    age: int = 1
    hits: int = 1
    missed: int = 0
    nearest: FloatArray = field(default_factory=lambda: np.zeros(3))
    """Offset of the measured centroid from the nearest point (moves with the body while coasting)."""
    pixels: int = 0
    centre_off: FloatArray | None = None
    """Offset of the leading part's fitted centre from the tracked point (None: none fitted last time)."""
    centre_f: PointFilter = field(default_factory=PointFilter)
    """The fitted centre's own filter (see Tracker.points)."""
    centroid_f: PointFilter = field(default_factory=PointFilter)
    vv_seen: float = math.inf
    """The velocity's variance (per axis) as of its last measurement (a coasting track keeps its estimate)."""
    handovers: int = 0
    """Times it went on from a measurement outside its gate that covered its body's silhouette (Tracker.update)."""


@dataclass(frozen=True)
class BodyMeasurement:
    centroid: FloatArray
    nearest: FloatArray
    distance: float
    link: int
    pixels: int
    lead: FloatArray
    """Mean of the points within LEAD_BAND_M of the nearest distance: what the filter tracks."""
    centre: FloatArray | None = None
    """Centre of the sphere fitted to that patch (None: not round, or not consistent with the distance)."""
    label: int = 0
    """Its connected-component label in this frame's image (0: none)."""
    overlap: dict[int, int] = field(default_factory=dict)
    """Track id -> pixels of this body's silhouette that were that track's body's in the previous frame."""


@dataclass(frozen=True)
class BodyResult:
    tracks: tuple[BodyTrack, ...]
    separation_m: float | None
    approach_mps: float | None
    nearest_link: int | None
    static_distance_m: float | None
    dynamic_distance_m: float | None
    status: tuple[str, ...]
    stats: dict[str, float]


class Tracker:
    """Constant-velocity Kalman tracks of body centroids, gated and greedily assigned.

    With isotropic process and measurement noise and an isotropic start, the 6x6 covariance is the same 2x2
    (position, velocity) block on each axis, so it is kept as three numbers per track."""

    def __init__(self, accel: float, gate_m: float, max_missed: int, meas_sigma: float = 0.01,
                 vel_sigma0: float = 2.0) -> None:
        self.accel, self.gate, self.max_missed = accel, gate_m, max_missed
        self.r2 = meas_sigma ** 2
        self.v0 = vel_sigma0
        self.tracks: list[_Track] = []
        self.next_id = 1
        self.stamp: float | None = None

    def reset(self) -> None:
        self.tracks, self.stamp = [], None

    def _predict(self, t: _Track, stamp: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        return cv_predict(t.pos, t.vel, t.p, max(stamp - t.stamp, 0.0), self.accel ** 2)

    def _points(self, t: _Track, m: BodyMeasurement | None, stamp: float) -> None:
        """Step the track's centre and centroid filters (after its own)."""
        a2 = self.accel ** 2
        t.centre_f.step(None if m is None else m.centre, stamp, a2, CENTRE_SIGMA_M ** 2, t.vel, float(t.p[2]))
        t.centroid_f.step(None if m is None else m.centroid, stamp, a2, CENTROID_SIGMA_M ** 2, t.vel, float(t.p[2]))

    def _took(self, t: _Track, m: BodyMeasurement, stamp: float) -> None:
        """The bookkeeping of a track that took measurement ``m`` (its own filter already updated)."""
        t.stamp, t.missed = stamp, 0
        t.age += 1
        t.hits += 1
        t.nearest = m.centroid - m.lead
        t.centre_off = None if m.centre is None else m.centre - m.lead
        t.pixels = m.pixels
        self._points(t, m, stamp)

    def update(self, meas: list[BodyMeasurement], stamp: float) -> list[tuple[_Track, BodyMeasurement | None]]:
        """Advance every track to ``stamp`` and assign ``meas``; returns (track, its measurement or None)."""
        if self.stamp is not None and stamp < self.stamp:  # time went backwards (a replay): start over
            self.reset()
        self.stamp = stamp
        preds = [self._predict(t, stamp) for t in self.tracks]
        pairs: list[tuple[float, int, int]] = []
        for ti, (x, _v, p) in enumerate(preds):
            s_ = p[0] + self.r2
            for mi, m in enumerate(meas):
                y = m.lead - x
                e2 = float(y @ y)
                if e2 / s_ <= CHI2_3_999 and e2 <= self.gate ** 2:
                    pairs.append((e2 / s_, ti, mi))
        used_t: set[int] = set()
        used_m: set[int] = set()
        out: list[tuple[_Track, BodyMeasurement | None]] = []
        for ti, mi in greedy(pairs, used_t, used_m):
            t, m = self.tracks[ti], meas[mi]
            x, v, p = preds[ti]
            t.pos, t.vel, t.p = cv_update(x, v, p, m.lead, self.r2)
            t.vv_seen = float(t.p[2])
            self._took(t, m, stamp)
            out.append((t, m))
        # handover: a body outside every gate whose silhouette covers at least HANDOVER_OVERLAP of the one an
        # unmatched track had last frame (of the smaller of the two) is that track's body, its tracked point
        # having jumped along it (the nearest part changed, forearm to hand): the track goes on from the new
        # point with its velocity and that velocity's variance (a body does not change speed because another
        # part of it became the nearest), instead of a new track from v = 0 while the old one coasts beside it,
        # one body counted twice
        hand: list[tuple[int, int, int]] = []
        for mi, m in enumerate(meas):
            if mi in used_m:
                continue
            for ti, t in enumerate(self.tracks):
                ov = m.overlap.get(t.id, 0)
                if ti not in used_t and ov > 0 and ov >= HANDOVER_OVERLAP * min(m.pixels, t.pixels):
                    hand.append((-ov, ti, mi))
        for ti, mi in greedy(hand, used_t, used_m):
            t, m = self.tracks[ti], meas[mi]
            _x, v, p = preds[ti]
            t.pos, t.vel, t.p = m.lead.copy(), v, np.array([self.r2, 0.0, p[2]])
            t.handovers += 1
            self._took(t, m, stamp)
            if t.centroid_f.current:
                # the centroid of the same silhouette is what stays continuous across the jump (the patch's own
                # velocity took in the slide along the body that ended in it): the centroid's filtered state
                # and covariance, moved by this frame's measured offset from the centroid to the new point
                c = t.centroid_f
                t.pos, t.vel, t.p = c.pos + (m.lead - m.centroid), c.vel.copy(), c.p.copy()
            t.vv_seen = float(t.p[2])
            out.append((t, m))
        keep: list[_Track] = []
        for ti, t in enumerate(self.tracks):
            if ti in used_t:
                keep.append(t)
                continue
            t.missed += 1
            if t.missed > self.max_missed:
                continue
            t.pos, t.vel, t.p = preds[ti]
            self._points(t, None, stamp)
            t.stamp = stamp
            t.age += 1
            keep.append(t)
            out.append((t, None))
        for mi, m in enumerate(meas):
            if mi in used_m:
                continue
            t = _Track(self.next_id, m.lead.copy(), np.zeros(3), np.array([self.r2, 0.0, self.v0 ** 2]), stamp,
                       vv_seen=self.v0 ** 2,
                       nearest=m.centroid - m.lead, pixels=m.pixels,
                       centre_off=None if m.centre is None else m.centre - m.lead)
            self._points(t, m, stamp)
            self.next_id += 1
            keep.append(t)
            out.append((t, m))
        self.tracks = keep
        return out


class BodyPerception:
    """The stateful part of perception: static scene, bodies, tracks. One per camera."""

    def __init__(self, cam: PinholeCamera, arm: ArmModel, perception: PerceptionConfig, camera: CameraConfig,
                 background: Background | None = None, background_problem: str | None = None) -> None:
        self.cam, self.arm = cam, arm
        self.cfg = perception
        self.sigma = camera.noise_m
        self.unit = camera.depth_unit_m
        self.rays = cam.ray_dirs().reshape(-1, 3)
        self.min_px = perception.body_min_px
        self.tracker = Tracker(perception.track_accel_mps2, perception.track_gate_m, perception.track_max_missed)
        self.boxes = render_boxes(cam, perception.static_boxes) if perception.static_boxes else None
        self.box_band = perception.background_sigma * camera.noise_m + 2.0 * camera.depth_unit_m
        self.background: Background | None = None
        self.background_problem = background_problem
        self._missing = np.zeros((cam.height, cam.width), dtype=np.uint16)
        self.change_frames = max(1, int(round(perception.background_change_s * camera.rate_hz)))
        self._boxes = np.ascontiguousarray((self.boxes if self.boxes is not None else
                                            np.full((cam.height, cam.width), np.inf, np.float32)).reshape(-1))
        self._prev: tuple[NDArray[np.int32] | None, NDArray[np.int64]] = (None, np.zeros(0, dtype=np.int64))
        """The previous frame's body labels (flat) and the track id that took each label (0: none)."""
        self.set_background(background, background_problem)

    def set_background(self, bg: Background | None, problem: str | None = None) -> None:
        if bg is not None and bg.depth.shape != (self.cam.height, self.cam.width):
            raise ValueError("background size does not match the camera")
        self.background = bg
        self.background_problem = problem
        self._missing[:] = 0
        shape = (self.cam.height, self.cam.width)
        self._bg_depth = (bg.depth if bg is not None else np.zeros(shape, np.float32)).reshape(-1)
        self._bg_band = (bg.band if bg is not None else np.zeros(shape, np.float32)).reshape(-1)

    def _centre(self, lead: FloatArray, fit: FloatArray, dist: float, segs: FloatArray, radii: FloatArray,
                labels: NDArray[np.int32], lab: int, depth: F32, pix: int) -> FloatArray | None:
        """The centre (world) of the sphere the body's leading part lies on, if it explains the measured distance.

        First the algebraic fit of the leading patch (:func:`fit_sphere`), then that refined by a robust
        geometric fit (:func:`refine_sphere`) to all of the body's points within REFINE_RADIUS_M of its nearest
        point: the algebraic fit weighs every point of the band alike, and where the band takes in some of a
        forearm, or the arm hides part of the hand, its centre was 2.6 cm off at p95 (7.7 mm for the refined
        one, ``softarm bench bodies`` seed 1). Without an algebraic fit the refinement starts 4 cm behind the
        nearest point. A candidate is kept when its radius is 1.5-15 cm, at least 12 points carry weight, its
        centre lies behind the patch as the camera sees it, and its own distance to the arm is at most 1.5 cm
        more than the nearest measured point's and at most HIDDEN_M less (its nearest part may be on the side
        the camera does not see); the refined one first, else the algebraic one, else None."""
        got = fit_sphere(fit, self.sigma)
        cands: list[tuple[FloatArray, float]] = []
        anchor = self.cam.position + self.rays[pix] * float(depth[pix])
        if got is not None:
            c0, r0 = self.cam.position + got[0], got[1]
        else:
            ray = anchor - self.cam.position
            c0, r0 = anchor + 0.04 * ray / float(np.linalg.norm(ray)), 0.04
        d0 = float(depth[pix])
        half = int(math.ceil(REFINE_RADIUS_M * max(self.cam.fx, self.cam.fy) / max(d0 - REFINE_RADIUS_M, 0.05)))
        row, col = divmod(pix, self.cam.width)
        win = np.array([max(row - half, 0), min(row + half + 1, self.cam.height), max(col - half, 0),
                        min(col + half + 1, self.cam.width)], dtype=np.int64)
        out = np.empty(6)
        refine_sphere(labels, lab, self.cam.width, win, depth, self.rays, self.cam.position, anchor,
                      REFINE_RADIUS_M, np.ascontiguousarray(c0), float(r0), REFINE_SCALE_M, REFINE_ITERS, out)
        if np.all(np.isfinite(out[:4])) and out[4] >= 12:
            cands.append((out[:3].copy(), float(out[3])))
        if got is not None:
            cands.append((self.cam.position + got[0], got[1]))
        lead_r2 = float((lead - self.cam.position) @ (lead - self.cam.position))
        for c, rad in cands:
            c_rel = c - self.cam.position
            if not 0.015 <= rad <= 0.15 or float(c_rel @ c_rel) <= lead_r2:
                continue
            dc = capsule_nearest(c, segs, radii)[0] - rad
            if -HIDDEN_M <= dc - dist <= 0.015:
                return c
        return None

    # ------------------------------------------------------------------ per frame

    def process(self, seen: F32, q: FloatArray | None, stamp: float) -> BodyResult:
        status: list[str] = []
        if self.background is None and self.boxes is None:
            status.append("no_background")
        if self.background_problem:
            status.append("background_refused")
        s = np.ascontiguousarray(seen, dtype=np.float32)
        shape = s.shape
        if q is None:  # no arm state: no distances, no tracks that could be trusted to mean anything
            self.tracker.reset()
            self._prev = (None, np.zeros(0, dtype=np.int64))
            status.append("no_arm_state")
            return BodyResult((), None, None, None, None, None, tuple(status), {})
        segs = np.ascontiguousarray(arm_segments(self.arm, q))
        radii = np.ascontiguousarray(self.arm.widths / 2.0)
        flat = s.reshape(-1)
        dyn8 = np.empty(flat.shape[0], dtype=np.uint8)
        miss8 = np.empty(flat.shape[0], dtype=np.uint8)
        res = np.empty(6)
        split_static(flat, self._bg_depth, self._bg_band, self._boxes, self.box_band, self.rays, self.cam.position,
                     segs, radii, dyn8, miss8, res)
        known, dev = int(res[4]), int(res[5])
        # the change monitor: static pixels seen missing, frame after frame
        missing = miss8.reshape(shape).view(bool)
        self._missing = np.where(missing, np.minimum(self._missing + 1, 65000), 0).astype(np.uint16)
        changed = int((self._missing >= self.change_frames).sum()) if missing.any() else 0
        if changed >= self.min_px:
            status.append("background_changed")
        if known > 100 and dev > 0.5 * known:
            status.append("background_mismatch")
        stats = {"static_pixels": float(res[2]), "dynamic_pixels": float(res[3]),
                 "background_changed_pixels": float(changed)}
        static_d = max(float(res[0]), 0.0) if res[2] > 0 else None
        dyn_d = max(float(res[1]), 0.0) if res[3] > 0 else None
        dyn = dyn8.reshape(shape)
        if res[3] >= self.min_px:
            n, labels, st, _c = cv2.connectedComponentsWithStats(dyn, connectivity=8)
            body_ids = np.flatnonzero(st[:, cv2.CC_STAT_AREA] >= self.min_px)
            body_ids = body_ids[body_ids > 0]
        else:
            n, labels, body_ids = 0, None, np.zeros(0, dtype=np.int64)
        meas: list[BodyMeasurement] = []
        if body_ids.size and labels is not None:
            remap = np.zeros(n, dtype=np.int32)
            remap[body_ids] = np.arange(1, body_ids.size + 1, dtype=np.int32)
            lab = remap[np.asarray(labels, dtype=np.int32)].reshape(-1)  # OpenCV 5 types labels as Mat | any
            m = body_ids.size + 1
            bd_ = np.empty(m)
            bp = np.empty(m, dtype=np.int64)
            bl = np.empty(m, dtype=np.int64)
            bc = np.empty((m, 3))
            bn = np.empty(m, dtype=np.int64)
            nearest_per_label(lab, m, flat, self.rays, self.cam.position, segs, radii, bd_, bp, bl, bc, bn)
            ps = np.empty((m, 3))
            pc = np.empty(m, dtype=np.int64)
            fs = np.empty((m, 14))
            leading_patch(lab, flat, self.rays, self.cam.position, segs, radii, bd_, LEAD_BAND_M, ps, pc, FIT_BAND_M,
                          fs)
            prev, prev_ids = self._prev
            ov = None
            if prev is not None and prev_ids.size > 1:
                ov = np.empty((m, prev_ids.size), dtype=np.int64)
                label_overlap(lab, prev, ov)
            for i in range(1, m):
                if bn[i] == 0:
                    continue
                pt = self.cam.position + self.rays[bp[i]] * float(flat[bp[i]])
                lead = ps[i] / pc[i] if pc[i] else pt
                dist = max(float(bd_[i]), 0.0)
                ctr = self._centre(lead, fs[i], float(bd_[i]), segs, radii, lab, i, flat, int(bp[i]))
                shared = {} if ov is None else {int(prev_ids[j]): int(ov[i, j]) for j in np.flatnonzero(ov[i])
                                                  if prev_ids[j] > 0}
                meas.append(BodyMeasurement(bc[i] / bn[i], pt, dist, int(bl[i]), int(bn[i]), lead, ctr, i, shared))
        pairs = self.tracker.update(meas, stamp)
        # this frame's silhouettes, by the track that took each, for the next frame's handover
        if meas and body_ids.size:
            ids = np.zeros(body_ids.size + 1, dtype=np.int64)
            for t, mm in pairs:
                if mm is not None:
                    ids[mm.label] = t.id
            self._prev = (lab, ids)
        else:
            self._prev = (None, np.zeros(0, dtype=np.int64))
        tracks: list[BodyTrack] = []
        for t, mm in pairs:
            pos = t.pos
            if mm is not None:
                pos = mm.nearest
                d, lk = mm.distance, mm.link
            else:
                dd, lk, _ = capsule_nearest(pos, segs, radii)
                d = max(dd, 0.0)
            # the separation's direction: from the leading part's centre where it was found, else from the point
            ctr = (mm.centre if mm is not None else (t.pos + t.centre_off if t.centre_off is not None else None))
            ref = pos if ctr is None else ctr
            v = t.vel
            # toward the axis of the link the measured nearest point is nearest to (the reported link): near a
            # joint the centre can be nearer the other link's axis, the two being about equally far there
            approach = approach_speed(t, ref, segs[lk:lk + 1], radii[lk:lk + 1], self.cfg.approach_sigma_max_mps)
            bv = body_velocity(t)
            tracks.append(BodyTrack(
                id=t.id, position=(float(pos[0]), float(pos[1]), float(pos[2])),
                velocity=(float(v[0]), float(v[1]), float(v[2])),
                sigma_pos_m=float(math.sqrt(max(float(t.p[0]), 0.0))),
                sigma_vel_mps=float(math.sqrt(max(float(t.p[2]), 0.0))),
                centroid=(float(pos[0] + t.nearest[0]), float(pos[1] + t.nearest[1]), float(pos[2] + t.nearest[2])),
                distance_m=d, nearest_link=lk,
                approach_mps=approach, pixels=t.pixels, age=t.age, missed=t.missed,
                approach_sigma_mps=float(math.sqrt(t.vv_seen)) if t.hits >= 2 else None,
                body_velocity=(float(bv[0]), float(bv[1]), float(bv[2]))))
        tracks.sort(key=lambda b: b.distance_m)
        stats["bodies"] = float(len(tracks))
        if tracks:
            near = tracks[0]
            sep: float | None = near.distance_m
            appr = near.approach_mps
            nl: int | None = near.nearest_link
        else:
            sep, appr, nl = math.inf, None, None
        return BodyResult(tuple(tracks), sep, appr, nl, static_d, dyn_d, tuple(status), stats)
