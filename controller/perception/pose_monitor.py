"""Is the camera still where the configuration says? The self-filter's residual, watched frame by frame.

The self-filter removes the arm's pixels by rendering it at the measured q through the configured pose.
If the camera is knocked, the rendered footprint no longer lands on the arm: inside it the camera sees the
background *behind* where the arm should be ("missing" pixels, :class:`calibration.ArmAgreement`), and the
arm's real pixels next to it become ghost obstacles. Something in front of the arm (a hand) makes pixels
nearer, not farther, so it does not count against the pose. A shift smaller than the self-filter's pad is
absorbed by the pad (and by design cannot be seen here): the map stays right.

The monitor keeps an exponential average of the missing share over frames with enough footprint pixels.
Above ``on`` (0.15) for ``frames_on`` (8) frames in a row the pose is **untrusted**: the worker reports the map as
stale (the service's vision-stale fallback: slower reference, V-VST stiffness) and says why in its stats
and status; only ``frames_off`` good frames in a row (below ``off``) trust it again, so a camera that was
knocked and stays knocked keeps the fallback until it is recalibrated (``softarm calibrate camera``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.control.arm_model import ArmModel
from controller.perception.calibration import ArmAgreement, arm_agreement
from controller.perception.camera_model import PinholeCamera


@dataclass(frozen=True)
class PoseMonitorSettings:
    on: float = 0.15
    """Averaged missing share above which a frame counts against the pose. Measured in simulation
    (160x120, noise 3 mm, the hand scene, random q): 0.0 at the true pose; averaged over 5 frames after a
    random 3 cm / 2 degree knock 0.17-0.9 (frontal camera: min 0.22, second view: min 0.17; the second view
    moved to (0.7, 0.2, 1.45): min 0.18 of 40 knocks, 0.0 at the true pose)."""
    off: float = 0.05
    frames_on: int = 8
    frames_off: int = 30
    alpha: float = 0.25
    """Weight of the newest frame in the average."""
    min_pixels: int = 0
    """Frames whose unoccluded footprint has fewer valid pixels carry no evidence (arm hidden or off-image);
    0: one per 500 image pixels, at least 8 (38 at 160x120, where the whole arm covers ~200)."""


class PoseMonitor:
    def __init__(self, cam: PinholeCamera, arm: ArmModel, *, pad: float, tol: float,
                 settings: PoseMonitorSettings | None = None) -> None:
        self.cam, self.arm, self.pad, self.tol = cam, arm, pad, tol
        self.s = settings or PoseMonitorSettings()
        self.residual = float("nan")
        """Averaged missing share (nan before the first frame with evidence)."""
        self.last: ArmAgreement | None = None
        self.untrusted = False
        self.changes = 0
        self._run = 0

    def update(self, depth_m: NDArray[np.floating], q: NDArray[np.float64] | None,
               renders: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None = None) -> bool:
        """Account for one frame taken at q; returns whether the pose is untrusted now. ``renders``: the arm's
        (near, padded near, padded far) at q with this monitor's pad, if already rendered."""
        if q is None:
            return self.untrusted
        a = arm_agreement(self.cam, self.arm, q, depth_m, pad=self.pad, tol=self.tol, renders=renders)
        self.last = a
        need = self.s.min_pixels or max(8, self.cam.pixels // 500)
        if a.matched + a.missing < need:
            return self.untrusted
        x = a.missing_fraction
        self.residual = x if math.isnan(self.residual) else (1 - self.s.alpha) * self.residual + self.s.alpha * x
        bad = self.residual > self.s.on
        good = self.residual < self.s.off
        if self.untrusted:
            self._run = self._run + 1 if good else 0
            if self._run >= self.s.frames_off:
                self.untrusted, self._run = False, 0
                self.changes += 1
        else:
            self._run = self._run + 1 if bad else 0
            if self._run >= self.s.frames_on:
                self.untrusted, self._run = True, 0
                self.changes += 1
        return self.untrusted

    def stats(self) -> dict[str, float]:
        out = {"pose_residual": self.residual, "camera_moved": float(self.untrusted)}
        if self.last is not None:
            out["pose_footprint_px"] = float(self.last.footprint)
            out["pose_missing_px"] = float(self.last.missing)
        return out
