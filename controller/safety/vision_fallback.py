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
``growth_m``): a protective stop of the reference for as long as vision is lost
(``perception.fallback_motion: stop``, the default), or, with ``away``, motion only *away* from the
remembered bodies — the reference holds while its direction has a component against F_R of the grown map
(:class:`AwayGate`) and moves on, at the reduced stale speed, while F_R is zero or the task leads away from
it; until frames return or an operator releases it. The retreat from a body still approaching and the
blind contact float are ``controller.safety.blind_guard``. The stiffness meanwhile is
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
from controller.perception.growth import arm_cap_m, clear_growth, cspace_levers, dilate, growth_cells
from controller.safety.fallback_grower import FallbackGrower, grow_snapshot

#: the growth functions live in controller.perception.growth (fusion uses them too); re-exported here
__all__ = ["AwayGate", "FallbackParams", "VisionFallback", "clear_growth", "cspace_levers", "dilate", "growth_cells"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
#: the grown map is rebuilt at most this often (and whenever the growth in cells changes)
REGROW_PERIOD_S = 0.02
#: the next regrow comes at the first cycle after REGROW_PERIOD_S: this much later at most (loops >= 200 Hz)
REGROW_SLACK_S = 0.005
#: grown snapshots carry negative sequence numbers (never a camera's): the C-Force sees a new update with the
#: same capture stamp, so moving-obstacle terms (which need a positive time step) stay off
GROWN_SEQ_BASE = -1


@dataclass
class FallbackParams:
    human_speed_mps: float = 1.6
    growth_max_m: float = 0.5
    hold: bool = True
    stiffness_pct: float = 30.0
    clear_m: float = 0.0
    """the growth stops this much (Cartesian) short of the arm's cell box at the loss (``arm_cap_m``)"""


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
        #: grows the map one regrow ahead on its own thread (controller.safety.fallback_grower); the service
        #: sets it, with the C-Force's prepare; None: every map is grown on the calling (loop) thread
        self.grower: FallbackGrower | None = None
        self.grown_here = 0  # maps grown on the calling thread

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
        if self.grower is not None:
            self.grower.forget()

    def leave(self) -> None:
        """Fresh frames again: forget the remembered map; the camera's snapshots take over."""
        self.active = self.held = self.released = False
        self._base = self._grown = None
        self.growth_m, self.growth_cells = math.nan, ()
        self.since = math.nan
        if self.grower is not None:
            self.grower.forget()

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
            self._cap_m = arm_cap_m(base, q, self.levers, p.growth_max_m, p.clear_m)
        used = min(p.human_speed_mps * max(0.0, base.age(now)), self._cap_m)
        cells = growth_cells(used, self.levers, cell)
        self._grown_at = now
        if self._grown is not None and cells == self.growth_cells:
            return self._grown
        grown = self.grower.ready(base, cells) if self.grower is not None else None
        if grown is None:  # the first map at the loss, or the thread fell behind: grown here, as always
            self._seq -= 1
            grown = grow_snapshot(base, cells, self._seq)
            self.grown_here += 1
        grown.stats["fallback_growth_m"] = used  # type: ignore[index]  # the dict grow_snapshot made
        self._grown = grown
        self.growth_m, self.growth_cells = used, cells
        if self.grower is not None:  # the cells the next regrow will need (it comes within a loop period of
            wanted: list[tuple[tuple[int, ...], int]] = []  # REGROW_PERIOD_S from now), grown meanwhile
            for dt in (REGROW_PERIOD_S, REGROW_PERIOD_S + REGROW_SLACK_S):
                nxt = growth_cells(min(p.human_speed_mps * max(0.0, base.age(now + dt)), self._cap_m), self.levers,
                                   cell)
                if nxt != cells and all(nxt != w for w, _ in wanted):
                    self._seq -= 1
                    wanted.append((nxt, self._seq))
            if wanted:
                self.grower.request(base, wanted)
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
