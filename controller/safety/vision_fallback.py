"""Vision lost: remember the last C-obstacle map, grow it at the assumed human speed, keep its repulsion.

When the camera stops, the last map is the best knowledge there is of where people were; dropping it
(F_R = 0) drives the arm blind into them. Instead, every body the map holds is assumed to have moved
towards the arm at up to ``perception.fallback_human_speed_mps`` since the frame's capture: the last map's
C-obstacle is box-dilated in C-space by

    r_j = ceil( delta / (rho_j * cell_j) ) cells along joint axis j,  delta = v_h * (now - capture stamp)

where rho_j is the Jacobian column bound of joint j (the distance from joint j to the farthest point of the
arm: sum of the distal link lengths plus half a link width), i.e. |dp| <= sum_j rho_j |dq_j| for every
point p of the arm. Derivation and what it does and does not cover: docs/supervisor.md. The growth stops
at ``perception.fallback_growth_max_m`` and never reaches into the cell box around the arm's configuration
when vision was lost (a C-obstacle that contains q gives no usable repulsion direction): a body may be
right next to the arm, so F_R pushes the arm away from it once; the map does not chase the arm (a
blind arm shoved on and on by a growing field is not a protective stop).

:class:`VisionFallback` also says what the service should do meanwhile and reports it (``mode``,
``growth_m``): motion only *away* from the remembered bodies — the reference holds (a protective stop) while
its direction has a component against F_R of the grown map (:class:`AwayGate`), and moves on, at the
reduced stale speed, while F_R is zero (no remembered body within the C-Force radius) or the task leads away
from it; until frames return or an operator releases it. The stiffness meanwhile is
``fallback_stiffness_pct``, never the V-VST maximum. After a
release the last map is served as it was seen, ungrown, and keeps its repulsion: the operator has vouched
that nothing moved into the arm's way, not that the bodies seen have gone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.control.arm_model import ArmModel
from controller.perception.cobstacle import CObstacleSnapshot

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
#: the grown map is rebuilt at most this often (and whenever the growth in cells changes)
REGROW_PERIOD_S = 0.02
#: grown snapshots carry negative sequence numbers (never a camera's): the C-Force sees a new update with the
#: same capture stamp, so moving-obstacle terms (which need a positive time step) stay off
GROWN_SEQ_BASE = -1


def cspace_levers(arm: ArmModel) -> FloatArray:
    """rho_j: distance from joint j to the farthest point of the arm (sum of distal lengths + half width)."""
    tail = np.cumsum(arm.lengths[::-1])[::-1]
    return np.asarray(tail + 0.5 * float(np.max(arm.widths)), dtype=float)


def growth_cells(delta_m: float, levers: FloatArray, cell: FloatArray) -> tuple[int, ...]:
    """Cells per axis a body that moved ``delta_m`` grows the C-obstacle by (see the module docstring)."""
    if not delta_m > 0.0:
        return tuple(0 for _ in levers)
    return tuple(int(math.ceil(delta_m / (float(r) * float(c)) - 1e-9)) if c > 0 else 0
                 for r, c in zip(levers, cell, strict=True))


def dilate(occ: BoolArray, cells: tuple[int, ...]) -> BoolArray:
    """Box dilation, separable: along each axis j a max filter of half-width cells[j]. Each axis is one
    running count (a cell is set when the window [i - r, i + r] holds any set cell): the cost does not grow
    with r, which matters because this runs on the loop thread (at 64^3 with r ~ 30 the shift-and-or form
    took tens of ms)."""
    out = np.asarray(occ, dtype=bool)
    for axis, r in enumerate(cells):
        n = out.shape[axis]
        r = min(int(r), n - 1)
        if r <= 0:
            continue
        c = np.cumsum(out, axis=axis, dtype=np.int32)
        pad = [(0, 0)] * out.ndim
        pad[axis] = (1, 0)
        c = np.pad(c, pad)  # c[k] = set cells before index k (k = 0..n)
        pad[axis] = (r, r)
        c = np.pad(c, pad, mode="edge")  # c[k] = count before clip(k - r, 0, n)
        hi = [slice(None)] * out.ndim
        lo = [slice(None)] * out.ndim
        hi[axis], lo[axis] = slice(2 * r + 1, 2 * r + 1 + n), slice(0, n)
        out = c[tuple(hi)] > c[tuple(lo)]  # any set cell in [i - r, i + r]
    return out if out is not occ else occ.copy()


def guard_cells(snap: CObstacleSnapshot, q: FloatArray) -> FloatArray:
    """(M, N) |index offset| of every occupied cell from q, in cells (fractional)."""
    idx = np.nonzero(snap.occupied)
    if idx[0].size == 0:
        return np.zeros((0, snap.ndim))
    cell = snap.cell_size
    cols = []
    for j, i in enumerate(idx):
        a = snap.axes[j]
        cols.append(np.abs(a[i] - float(q[j])) / (cell[j] if cell[j] > 0 else 1.0))
    return np.stack(cols, axis=1)


def clear_growth(offsets: FloatArray, want: tuple[int, ...], levers: FloatArray, cell: FloatArray,
                 delta_m: float) -> tuple[tuple[int, ...], float]:
    """The largest growth <= ``want`` (by shrinking delta) that leaves q's own cell box (|offset| < 1 cell on
    every axis) free; returns (cells, delta actually used)."""
    def clear(r: tuple[int, ...]) -> bool:
        return offsets.size == 0 or bool(np.min(np.max(offsets - np.asarray(r, dtype=float), axis=1)) >= 1.0)

    if clear(want):
        return want, delta_m
    # candidate deltas: the breakpoints where some axis gains a cell, below delta_m, largest first
    cands = sorted({n * float(r) * float(c) for r, c, w in zip(levers, cell, want, strict=True)
                    for n in range(0, w + 1) if n * float(r) * float(c) < delta_m}, reverse=True)
    # Trying every candidate against every occupied cell cost ~100 ms on a 40 %-occupied 32^3 map (it runs on
    # the loop thread when vision is lost: past the boards' 50 ms watchdog). Instead, once over the cells:
    # cell i blocks a growth d when on every axis r_j(d) >= floor(offset_ij), i.e. when d > T_i =
    # max_j (floor(offset_ij) - 1 + 1e-9) u_j (u = lever x cell; an axis with floor(offset) = 0 always
    # blocks). So every d <= min_i T_i is clear; the exact test confirms, from two candidates above it down.
    start = _first_clear_candidate(offsets, levers, cell, cands)
    for d in cands[start:]:
        r = growth_cells(d, levers, cell)
        if clear(r):
            return r, d
    return tuple(0 for _ in want), 0.0


def _first_clear_candidate(offsets: FloatArray, levers: FloatArray, cell: FloatArray, cands: list[float]) -> int:
    """Index into ``cands`` (descending) from which the exact test need run: two above the largest candidate
    the per-cell thresholds say is clear (float rounding at a breakpoint cannot skip a clear one)."""
    if offsets.size == 0 or not cands:
        return 0
    u = np.asarray(levers, dtype=float) * np.asarray(cell, dtype=float)
    k = np.floor(offsets)
    with np.errstate(invalid="ignore"):
        t = np.where(k >= 1.0, np.where(u > 0.0, (k - 1.0 + 1e-9) * u, np.inf), -np.inf)
    d_star = float(t.max(axis=1).min())
    first = next((i for i, d in enumerate(cands) if d <= d_star), len(cands))
    return max(0, first - 2)


@dataclass
class FallbackParams:
    human_speed_mps: float = 1.6
    growth_max_m: float = 0.5
    hold: bool = True
    stiffness_pct: float = 30.0


class VisionFallback:
    """The vision-lost state: the remembered map, its growth, the hold, and what telemetry says."""

    def __init__(self, arm: ArmModel, params: FallbackParams) -> None:
        self.params = params
        self.levers = cspace_levers(arm)
        self.active = False       # vision is stale
        self.held = False         # protective stop of the reference (until fresh frames or release)
        self.released = False     # an operator released the hold while vision is still lost
        self.since = math.nan
        self.growth_m = math.nan  # Cartesian growth of the map served now (NaN: no map / not active)
        self.growth_cells: tuple[int, ...] = ()
        self._base: CObstacleSnapshot | None = None
        self._grown: CObstacleSnapshot | None = None
        self._grown_at = -math.inf
        self._cap_m = math.nan  # the growth that reaches the arm's cell box at the loss (set on the first call)
        self._seq = GROWN_SEQ_BASE

    @property
    def served(self) -> bool:
        """A grown map has been handed out since vision was lost."""
        return self._grown is not None

    @property
    def mode(self) -> str:
        """'' (vision fine), 'hold' (protective stop), 'away' (moving on, only away from the remembered bodies)
        or 'released' (an operator released it: moving on the last map as seen)."""
        if not self.active:
            return ""
        if self.released:
            return "released"
        return "hold" if self.held else "away"

    def enter(self, now: float, last: CObstacleSnapshot | None) -> None:
        """Vision went stale: remember ``last`` (the newest snapshot there was) and hold if configured."""
        self.active, self.since = True, now
        self.held, self.released = self.params.hold, False
        self._base = last
        self._grown, self._grown_at, self._cap_m = None, -math.inf, math.nan
        self.growth_m, self.growth_cells = math.nan, ()

    def leave(self) -> None:
        """Fresh frames again: forget the remembered map; the camera's snapshots take over."""
        self.active = self.held = self.released = False
        self._base = self._grown = None
        self.growth_m, self.growth_cells = math.nan, ()
        self.since = math.nan

    def release(self) -> bool:
        """Operator release (vision still lost); False when there was nothing to release."""
        if not self.active or self.released:
            return False
        self.held, self.released = False, True  # the operator vouches for the path: no growth from now on
        self._grown, self._grown_at = None, -math.inf
        return True

    def snapshot(self, now: float, q: FloatArray) -> CObstacleSnapshot | None:
        """The remembered map grown to ``now`` (None: there never was one). Rebuilt when the growth in cells
        changes, at most every REGROW_PERIOD_S."""
        base = self._base
        if base is None:
            return None
        if self.released:
            self.growth_m, self.growth_cells = 0.0, ()
            return base
        if self._grown is not None and now - self._grown_at < REGROW_PERIOD_S:
            return self._grown
        p = self.params
        cell = base.cell_size
        if math.isnan(self._cap_m):  # once, at the configuration where vision was lost
            top = growth_cells(p.growth_max_m, self.levers, cell)
            self._cap_m = clear_growth(guard_cells(base, q), top, self.levers, cell, p.growth_max_m)[1]
        used = min(p.human_speed_mps * max(0.0, base.age(now)), self._cap_m)
        cells = growth_cells(used, self.levers, cell)
        self._grown_at = now
        if self._grown is not None and cells == self.growth_cells:
            return self._grown
        occ = dilate(base.occupied, cells) if any(cells) else base.occupied
        self._seq -= 1
        stats = dict(base.stats)
        stats["occupied_cells"] = float(np.count_nonzero(occ))
        stats["fallback_growth_m"] = used
        self._grown = CObstacleSnapshot(occ, base.axes, base.stamp, self._seq, base.occluded, None, stats)
        self.growth_m, self.growth_cells = used, cells
        return self._grown


#: |cos| of the angle between the task direction and F_R below which the motion counts as neither towards
#: nor away (hysteresis between holding and moving on)
AWAY_COS = 0.1


class AwayGate:
    """Vision lost: may the reference move on? Only away from the remembered bodies: not when its direction
    ``d`` (target - hold point) has a component against F_R of the grown map beyond AWAY_COS; it moves on
    again once F_R is zero or ``d`` leads away from it for ``resume_s`` without interruption."""

    def __init__(self, resume_s: float) -> None:
        self.resume_s = resume_s
        self._ok_since = math.nan

    def reset(self) -> None:
        self._ok_since = math.nan

    @staticmethod
    def towards(f_r: FloatArray | list[float], d: FloatArray | list[float]) -> float:
        """cos of the angle between d and -F_R (> 0: d leads towards the remembered bodies); 0 when F_R or d
        is zero."""
        f = [float(x) for x in f_r]
        v = [float(x) for x in d]
        nf = math.sqrt(sum(x * x for x in f))
        nd = math.sqrt(sum(x * x for x in v))
        if nf == 0.0 or nd == 0.0:
            return 0.0
        return -sum(a * b for a, b in zip(f, v, strict=True)) / (nf * nd)

    def must_hold(self, f_r: FloatArray | list[float], d: FloatArray | list[float]) -> bool:
        return self.towards(f_r, d) > AWAY_COS

    def may_move(self, now: float, f_r: FloatArray | list[float], d: FloatArray | list[float]) -> bool:
        if self.towards(f_r, d) > -AWAY_COS and any(float(x) != 0.0 for x in f_r):
            self._ok_since = math.nan
            return False
        if self._ok_since != self._ok_since:
            self._ok_since = now
        return now - self._ok_since >= self.resume_s
