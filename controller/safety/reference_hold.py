"""The reference holds instead of pulling: a protective stop that never drags the arm into a body.

Two situations stop the point-to-point reference (issue 20):

- **vision lost** (``controller.safety.vision_fallback``): nothing says where people are now, so the arm
  must not move on towards where they were last seen;
- **held off by a body** (camera working): F_R sits at its clamp (``cforce.max_force_nm``), or the arm has
  made no progress towards its target for ``control.hold_no_progress_s`` while F_R acts. A reference that
  keeps moving then keeps pulling (through the leash, ``control.cforce_leash_rad``, with Kp * leash)
  and creeps the arm into the body it is held off by.

While held, the attractor is a *hold point*, not the moving reference: it starts where the arm is, and it
follows the arm whenever the arm is pushed (by a body, or by F_R) more than ``control.hold_yield_rad``
from it, so the PD pulls back with at most Kp * hold_yield_rad and never towards a body that pushed the
arm away. A saturation hold resumes (the reference re-planned from the hold point to the same target,
position continuous) once F_R has stayed below half its clamp for ``control.hold_resume_s``; a vision
hold only when frames return or an operator sends ``release``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
#: F_R within this fraction of its clamp on some joint counts as saturated
SATURATED_FRACTION = 0.98
#: ... and below this fraction on every joint as released from saturation
RELEASE_FRACTION = 0.5


class ReferenceHold:
    """A hold point with a yield band, and why it holds ('' = not holding)."""

    def __init__(self, n: int, yield_rad: float) -> None:
        self.yield_rad = yield_rad
        self.reason = ""
        self.since = math.nan
        self.q = np.zeros(n)
        self._placed = False

    @property
    def active(self) -> bool:
        return bool(self.reason)

    @property
    def placed(self) -> bool:
        """The hold point has been put at the arm (by the first :meth:`point` call since engaging)."""
        return self._placed

    def engage(self, reason: str, now: float) -> None:
        """Hold from the next :meth:`point` call on, at the arm's configuration then."""
        if not self.reason:
            self.since = now
            self._placed = False
        self.reason = reason

    def clear(self) -> None:
        self.reason = ""
        self.since = math.nan
        self._placed = False

    def unplace(self) -> None:
        """Put the hold point at the arm again at the next call (e.g. after the loop stopped commanding)."""
        self._placed = False

    def point(self, q: FloatArray) -> FloatArray:
        """The attractor while held: the hold point after yielding to the arm's displacement."""
        h = self.q
        if not self._placed:
            h[:] = q
            self._placed = True
            return h
        y = self.yield_rad
        for j in range(h.size):
            e = float(h[j]) - float(q[j])
            if e > y:
                h[j] = float(q[j]) + y
            elif e < -y:
                h[j] = float(q[j]) - y
        return h


class SaturationWatch:
    """Decides the 'held off by a body' hold: engage on a saturated F_R or no progress, resume when F_R eases."""

    def __init__(self, limits: Sequence[float], no_progress_s: float, resume_s: float, progress_rad: float) -> None:
        self.sat = [SATURATED_FRACTION * float(x) for x in limits]
        self.rel = [RELEASE_FRACTION * float(x) for x in limits]
        self.no_progress_s, self.resume_s, self.progress_rad = no_progress_s, resume_s, progress_rad
        self._best = math.inf
        self._progress_t = math.nan
        self._calm_since = math.nan

    def reset(self, now: float = math.nan) -> None:
        self._best, self._progress_t, self._calm_since = math.inf, now, math.nan

    def engage_reason(self, now: float, f_r: Sequence[float], err: float) -> str:
        """'saturated' / 'no_progress' when the reference should stop pulling now, else ''. ``err``: the
        max-joint distance to the target."""
        if not any(f_r):
            self.reset(now)
            return ""
        if any(abs(x) >= s for x, s in zip(f_r, self.sat, strict=True)):
            return "saturated"
        if self._progress_t != self._progress_t or err < self._best - self.progress_rad:
            self._best, self._progress_t = min(err, self._best), now
            return ""
        return "no_progress" if now - self._progress_t >= self.no_progress_s else ""

    def may_resume(self, now: float, f_r: Sequence[float]) -> bool:
        """True once F_R has stayed below half its clamp on every joint for ``resume_s``."""
        if any(abs(x) > r for x, r in zip(f_r, self.rel, strict=True)):
            self._calm_since = math.nan
            return False
        if self._calm_since != self._calm_since:
            self._calm_since = now
        if now - self._calm_since >= self.resume_s:
            self.reset(now)
            return True
        return False
