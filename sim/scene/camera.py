"""The simulated depth camera: the scene plus the arm at q, as a real sensor would report it.

Adds what makes perception hard on real hardware: Gaussian depth noise, dropped (0) pixels, a range limit
(beyond it: 0), quantisation to the wire's depth unit. Rate and latency are the driver's business
(``softarm camera --source sim``); ``render_counts`` is the API other code calls to get a frame at q.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from controller.config.perception import CameraConfig
from controller.control.arm_model import ArmModel
from controller.perception.arm_depth import render_arm
from controller.perception.camera_model import PinholeCamera
from sim.scene.shapes import Scene


class SimDepthCamera:
    def __init__(self, camera: CameraConfig, arm: ArmModel, scene: Scene, seed: int = 0) -> None:
        self.cfg = camera
        self.cam = PinholeCamera.from_config(camera)
        self.arm = arm
        self.scene = scene
        self.rng = np.random.default_rng(seed)

    def true_depth(self, q: NDArray[np.float64] | None, t: float = 0.0) -> NDArray[np.float64]:
        """Noise-free depth (m, inf where nothing is hit) of the scene with the arm at q (None: no arm)."""
        d = self.scene.depth(self.cam, t)
        if q is not None:
            near, _ = render_arm(self.cam, self.arm, np.asarray(q, dtype=float))
            np.minimum(d, near, out=d)
        return d

    def render_metres(self, q: NDArray[np.float64] | None, t: float = 0.0, *,
                      noise: bool = True) -> NDArray[np.float64]:
        """What the sensor reports in metres: noise, dropouts and out-of-range pixels as 0."""
        d = self.true_depth(q, t)
        if noise and self.cfg.noise_m > 0:
            d = d + self.rng.normal(0.0, self.cfg.noise_m, d.shape)
        bad = ~np.isfinite(d) | (d <= 0) | (d > self.cfg.max_range_m)
        if noise and self.cfg.invalid_fraction > 0:
            bad |= self.rng.random(d.shape) < self.cfg.invalid_fraction
        return np.where(bad, 0.0, d)

    def render_counts(self, q: NDArray[np.float64] | None, t: float = 0.0, *, noise: bool = True) -> NDArray[np.uint16]:
        """The frame as uint16 counts of ``camera.depth_unit_m`` (0 = invalid): the wire payload."""
        m = self.render_metres(q, t, noise=noise)
        c = np.rint(m / self.cfg.depth_unit_m)
        c[(c < 1) | (c > 65535)] = 0
        c[m == 0] = 0
        return c.astype(np.uint16)


#: The second simulated view: 26 degrees to the right of the default frontal camera and 15 cm below it, 1.6 m
#: from the workspace centre, so it sees past what hides the arm from the first (config/examples/two_cameras.yaml).
#: At the frontal camera's height, (0.7, 0.35, 1.45), the table top under the arm's base fell inside link 1's
#: lateral margin in some frames (every link-1 pose covers the base, so all of C-space was marked), which held
#: the Fig. 12 strike off its target; 15 cm lower that happened in none of 120 frames (docs/perception.md).
SECOND_VIEW = {"position_m": (0.7, 0.2, 1.45), "look_at_m": (0.0, 0.35, 0.0)}


def second_view(cam: CameraConfig, name: str = "cam1") -> CameraConfig:
    """``cam`` (intrinsics, noise, rate) moved to :data:`SECOND_VIEW` and renamed."""
    return replace(cam, name=name, roll_deg=0.0, **SECOND_VIEW)  # type: ignore[arg-type]
