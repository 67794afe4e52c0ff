"""The simulated camera's render caches: pixel rays once per camera, a shape's image once per (shape, camera)
— and never an image of another camera or another pose of a shape."""

from __future__ import annotations

import numpy as np
import pytest
from perception_helpers import small_config

from controller.perception.camera_model import PinholeCamera
from sim.scene import shapes
from sim.scene.shapes import Box, Capsule, Scene, Sphere, moving_hand, room, shape_depth


def _camera() -> PinholeCamera:
    return PinholeCamera.from_config(small_config(grid=8, width=80).camera)


def _direct(scene_shapes: list[shapes.Shape], cam: PinholeCamera) -> np.ndarray:
    out = np.full((cam.height, cam.width), np.inf)
    for s in scene_shapes:
        np.minimum(out, s.depth(cam), out=out)
    return out


def test_rays_are_computed_once_read_only_and_follow_the_pose() -> None:
    cam = _camera()
    r = cam.ray_dirs()
    assert cam.ray_dirs() is r
    with pytest.raises(ValueError):
        r[0, 0, 0] = 1.0
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    moved = cam.with_pose(cam.position + 0.1, cam.rotation @ turn)
    assert not np.allclose(moved.ray_dirs(), r)
    u, v = 7, 5  # a pixel's ray is the camera's own rotation applied to its normalised coordinates
    d_cam = np.array([(u - moved.cx) / moved.fx, (v - moved.cy) / moved.fy, 1.0])
    assert np.allclose(moved.ray_dirs()[v, u], moved.rotation @ d_cam)


def test_cached_shape_images_equal_fresh_renders_for_every_camera_and_time() -> None:
    cam = _camera()
    other = cam.with_pose(cam.position + np.array([0.05, 0.0, 0.0]), cam.rotation)
    hand = moving_hand()
    for t in (0.0, 0.4, 0.8, 0.4):
        for c in (cam, other, cam):
            parts = [*room(), hand(t)]
            got = Scene(parts).depth(c)
            assert np.array_equal(got, _direct(parts, c))
    assert len(shapes._DEPTH_CACHE) <= shapes.DEPTH_CACHE_SIZE  # noqa: SLF001 - the bound is the point


def test_a_cached_image_is_read_only_and_an_unhashable_shape_is_rendered_directly() -> None:
    cam = _camera()
    img = shape_depth(Sphere((0.2, 0.3, 0.0), 0.05), cam)
    with pytest.raises(ValueError):
        img[0, 0] = 0.0
    odd = Box(np.array([-0.1, 0.0, -0.1]), np.array([0.1, 0.2, 0.1]))  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        hash(odd)
    assert np.array_equal(shape_depth(odd, cam), odd.depth(cam))
    cap = Capsule((0.0, 0.2, 0.0), (0.2, 0.3, 0.0), 0.04)
    assert np.array_equal(Scene([cap, odd]).depth(cam), _direct([cap, odd], cam))
