"""The pinhole depth camera as geometry: world-from-camera pose, pixel rays and projection.

Conventions (OpenCV): camera x right, y down, z along the optical axis. The image "up" follows world +y
(the arm's vertical plane), so the default camera at z = 1.6 m looking at -z sees world +x to the right.
Rays are scaled so their camera-z component is 1: the ray parameter *is* the depth along the optical axis,
which is what a depth camera reports.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from controller.config.perception import CameraConfig

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PinholeCamera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    position: FloatArray
    """Camera centre in the world (m)."""
    rotation: FloatArray
    """3x3 world-from-camera rotation: its columns are the camera x, y, z axes in world coordinates."""

    @classmethod
    def from_config(cls, cam: CameraConfig) -> PinholeCamera:
        pos = np.asarray(cam.position_m, dtype=float)
        fwd = np.asarray(cam.look_at_m, dtype=float) - pos
        norm = float(np.linalg.norm(fwd))
        if norm < 1e-9:
            raise ValueError("camera.look_at_m must differ from camera.position_m")
        fwd /= norm
        up = np.array([0.0, 1.0, 0.0])
        if abs(float(fwd @ up)) > 0.999:  # looking straight up or down: take world -z as image "up"
            up = np.array([0.0, 0.0, -1.0])
        right = np.cross(fwd, up)
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        rot = np.stack([right, down, fwd], axis=1)
        if cam.roll_deg:
            c, s = np.cos(np.radians(cam.roll_deg)), np.sin(np.radians(cam.roll_deg))
            rot = rot @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return cls(cam.width, cam.height, cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px, pos, rot)

    def with_pose(self, position: FloatArray, rotation: FloatArray) -> PinholeCamera:
        """The same intrinsics at another pose (calibration, a knocked camera in simulation)."""
        return replace(self, position=np.asarray(position, dtype=float), rotation=np.asarray(rotation, dtype=float))

    def look_at_roll(self, distance: float = 1.0) -> tuple[FloatArray, float]:
        """(look_at point ``distance`` m along the optical axis, roll in degrees) that reproduce this pose
        through :meth:`from_config` (the inverse used to write a calibrated pose to the configuration)."""
        fwd = self.rotation[:, 2]
        up = np.array([0.0, 1.0, 0.0])
        if abs(float(fwd @ up)) > 0.999:
            up = np.array([0.0, 0.0, -1.0])
        right0 = np.cross(fwd, up)
        right0 /= np.linalg.norm(right0)
        down0 = np.cross(fwd, right0)
        roll = float(np.degrees(np.arctan2(down0 @ self.rotation[:, 0], right0 @ self.rotation[:, 0])))
        return self.position + distance * fwd, roll

    @property
    def pixels(self) -> int:
        return self.width * self.height

    def ray_dirs(self) -> FloatArray:
        """(H, W, 3) world ray directions through pixel centres, camera-z component 1 (t = depth).

        Computed once per camera (the geometry is immutable: a new pose is a new camera, :meth:`with_pose`)
        and returned read-only: a renderer asks for them per shape per frame."""
        cached = self.__dict__.get("_ray_dirs")
        if cached is None:
            u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
            d_cam = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], axis=-1)
            cached = np.asarray(d_cam @ self.rotation.T)
            cached.flags.writeable = False
            object.__setattr__(self, "_ray_dirs", cached)  # a cache, not a field: frozen stays frozen
        return cached

    def to_camera(self, pts: FloatArray) -> FloatArray:
        """World points (..., 3) in camera coordinates."""
        return np.asarray((np.asarray(pts, dtype=float) - self.position) @ self.rotation)

    def project(self, pts: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Pixel coordinates (u, v) and depth of world points (..., 3)."""
        pc = self.to_camera(pts)
        z = pc[..., 2]
        return self.fx * pc[..., 0] / z + self.cx, self.fy * pc[..., 1] / z + self.cy, z

    def back_project(self, depth: NDArray[np.floating]) -> FloatArray:
        """(H, W, 3) world points of a depth image (metres along the optical axis)."""
        return np.asarray(self.position + self.ray_dirs() * np.asarray(depth, dtype=float)[..., None])

    def pixel_pitch(self, depth: float) -> float:
        """World size of one pixel at ``depth`` (the coarser axis)."""
        return depth / min(self.fx, self.fy)

    def key(self) -> tuple[float, ...]:
        """Numbers that fully define the geometry (cache keys)."""
        return (self.width, self.height, self.fx, self.fy, self.cx, self.cy,
                *self.position.round(9).tolist(), *self.rotation.round(9).ravel().tolist())
