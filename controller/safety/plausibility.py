"""A joint the controller drives that does not move at all: a frozen encoder or a blocked joint.

An encoder that freezes while its frames stay valid (CRC right, counter advancing) passes every check of
the fieldbus. The controller then never sees the joint reach its reference and drives it to the stop.
What gives it away is physics: a joint asked to move (|q_ref - q| at least ``min_error_rad``, no C-Force
acting, which could legitimately hold it still) moves by less than ``min_motion_rad`` for ``window_s``.
Nothing in free motion does that; a joint blocked by something the camera does not see does too, and
stopping is right for both, so the reason says both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


class MotionCheck:
    def __init__(self, n: int, window_s: float, min_error_rad: float, min_motion_rad: float) -> None:
        self.window_s, self.min_error_rad, self.min_motion_rad = window_s, min_error_rad, min_motion_rad
        self._t0 = [math.nan] * n
        self._q0 = [0.0] * n

    @property
    def enabled(self) -> bool:
        return self.window_s > 0.0

    def reset(self) -> None:
        for j in range(len(self._t0)):
            self._t0[j] = math.nan

    def stalled_for(self, now: float) -> float:
        """How long the longest-open window has run (s; 0 when none): a driven joint that has not moved."""
        open_t = [now - t for t in self._t0 if t == t]
        return max(open_t, default=0.0)

    def update(self, now: float, q: Sequence[float], error: Sequence[float], exempt: bool) -> str:
        """The fault reason ('' when plausible). ``error`` = q_ref - q; ``exempt``: a C-Force acts."""
        if exempt:
            self.reset()
            return ""
        t0, q0 = self._t0, self._q0
        for j, (x, e) in enumerate(zip(q, error, strict=True)):
            if abs(e) < self.min_error_rad:
                t0[j] = math.nan
            elif t0[j] != t0[j] or abs(x - q0[j]) >= self.min_motion_rad:  # (re)start the window here
                t0[j], q0[j] = now, x
            elif now - t0[j] >= self.window_s:
                return (f"joint {j + 1} did not move ({abs(x - q0[j]):.1e} rad in {now - t0[j]:.2f} s) while "
                        f"driven {e:+.3f} rad from its reference: stuck encoder or blocked joint")
        return ""
