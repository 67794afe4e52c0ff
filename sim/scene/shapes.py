"""Simulated workspace seen by the depth camera: table, back wall, spheres/ellipsoids, a person as capsules.

Every shape answers ``depth(cam)``: the nearest hit along each pixel ray (inf where missed), so a scene
renders by taking the per-pixel minimum. Moving shapes (a hand approaching the arm) are functions of
time. Presets ``empty``, ``beside``, ``between`` and ``hand`` are the benchmark and demo scenes.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from controller.config.perception import StaticBoxConfig
from controller.perception.camera_model import PinholeCamera
from controller.perception.raycast import render

FloatArray = NDArray[np.float64]
Vec = tuple[float, float, float]


def _rays(cam: PinholeCamera) -> FloatArray:
    return cam.ray_dirs().reshape(-1, 3)


@dataclass(frozen=True)
class Box:
    lo: Vec
    hi: Vec

    def depth(self, cam: PinholeCamera) -> FloatArray:
        d = _rays(cam)
        o = cam.position
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (np.asarray(self.lo) - o) / d
            t2 = (np.asarray(self.hi) - o) / d
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (tmax >= np.maximum(tmin, 0.0))
        return np.where(hit, np.maximum(tmin, 0.0), np.inf).reshape(cam.height, cam.width)


@dataclass(frozen=True)
class Ellipsoid:
    centre: Vec
    semi_axes: Vec

    def depth(self, cam: PinholeCamera) -> FloatArray:
        s = np.asarray(self.semi_axes)
        d = _rays(cam) / s
        o = (cam.position - np.asarray(self.centre)) / s
        a = np.einsum("ij,ij->i", d, d)
        b = d @ o
        c = float(o @ o) - 1.0
        h = b * b - a * c
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(h)) / a
        return np.where((h >= 0) & (t > 0), t, np.inf).reshape(cam.height, cam.width)


def Sphere(centre: Vec, radius: float) -> Ellipsoid:  # noqa: N802 (a constructor)
    return Ellipsoid(centre, (radius, radius, radius))


@dataclass(frozen=True)
class Capsule:
    a: Vec
    b: Vec
    radius: float

    def depth(self, cam: PinholeCamera) -> FloatArray:
        near, _ = render(cam, np.array([[self.a, self.b]]), np.array([self.radius]))
        return near


Shape = Box | Ellipsoid | Capsule


@dataclass
class Scene:
    static: list[Shape] = field(default_factory=list)
    moving: list[Callable[[float], Shape]] = field(default_factory=list)
    """Shapes as functions of time (s)."""

    def shapes(self, t: float = 0.0) -> list[Shape]:
        return [*self.static, *(f(t) for f in self.moving)]

    def depth(self, cam: PinholeCamera, t: float = 0.0) -> FloatArray:
        out = np.full((cam.height, cam.width), np.inf)
        key = cam.key()
        for s in self.shapes(t):
            np.minimum(out, shape_depth(s, cam, key), out=out)
        return out


#: Recently rendered (shape, camera) pairs. A shape is an immutable value, so its image from one camera never
#: changes: the table and the wall, rebuilt as equal values for every frame of the demo's truth scene, are
#: rendered once instead of at 30 Hz (the simulated camera shares two cores with the real-time simulation).
#: Moving shapes miss and age out; the bound keeps memory at a few MB at 160x120.
_DEPTH_CACHE: OrderedDict[tuple[Shape, tuple[float, ...]], FloatArray] = OrderedDict()
DEPTH_CACHE_SIZE = 16
_DEPTH_LOCK = threading.Lock()


def shape_depth(shape: Shape, cam: PinholeCamera, key: tuple[float, ...] | None = None) -> FloatArray:
    """``shape.depth(cam)``, read-only, from the cache when this shape was rendered by this camera before (a
    shape built from unhashable parts, e.g. numpy vectors, is rendered every time)."""
    k = (shape, cam.key() if key is None else key)
    try:
        with _DEPTH_LOCK:
            hit = _DEPTH_CACHE.get(k)
            if hit is not None:
                _DEPTH_CACHE.move_to_end(k)
                return hit
    except TypeError:  # unhashable
        return shape.depth(cam)
    d = shape.depth(cam)
    d.flags.writeable = False
    with _DEPTH_LOCK:
        _DEPTH_CACHE[k] = d
        while len(_DEPTH_CACHE) > DEPTH_CACHE_SIZE:
            _DEPTH_CACHE.popitem(last=False)
    return d


def wall(z: float = -0.6) -> Box:
    """A wall behind the arm plane, so every pixel has a valid return."""
    return Box((-5.0, -5.0, z - 0.05), (5.0, 5.0, z))


def room() -> list[Shape]:
    """A table 10 cm below the arm's base (the arm stands on a pedestal) and a wall behind it."""
    return [Box((-1.2, -0.9, -0.5), (1.2, -0.10, 0.5)), wall()]


def room_static_boxes() -> tuple[StaticBoxConfig, ...]:
    """``room()`` as the configured static scene (``perception.static_boxes``) a deployment would write."""
    out = []
    for name, shape in zip(("table", "wall"), room(), strict=True):
        assert isinstance(shape, Box)
        lo, hi = shape.lo, shape.hi
        out.append(StaticBoxConfig(name, (lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])))
    return tuple(out)


def person_beside(x: float = 0.78, reach: float = 0.32) -> list[Shape]:
    """Standing to the right of the arm, forearm and hand reaching into its workspace."""
    shoulder = (x - 0.12, 0.50, 0.05)
    hand = (x - 0.12 - reach, 0.36, 0.05)
    return [Capsule((x, -0.1, 0.0), (x, 0.55, 0.0), 0.16), Ellipsoid((x, 0.85, 0.0), (0.09, 0.12, 0.1)),
            Capsule(shoulder, hand, 0.045), Sphere(hand, 0.055)]


def person_between() -> list[Shape]:
    """Leaning between camera and arm: the torso hides the whole workspace."""
    return [Ellipsoid((0.0, 0.3, 0.55), (1.0, 0.8, 0.12))]


def moving_hand(period_s: float = 4.0, start: Vec = (0.75, 0.35, 0.05), end: Vec = (0.25, 0.35, 0.05),
                radius: float = 0.05) -> Callable[[float], Shape]:
    """A hand going back and forth between ``start`` and ``end`` (cosine profile)."""
    s, e = np.asarray(start), np.asarray(end)

    def at(t: float) -> Shape:
        w = 0.5 - 0.5 * np.cos(2 * np.pi * t / period_s)
        c = s + w * (e - s)
        return Sphere((float(c[0]), float(c[1]), float(c[2])), radius)

    return at


def moving_forearm(period_s: float = 4.0) -> Callable[[float], Shape]:
    hand = moving_hand(period_s)

    def at(t: float) -> Shape:
        h = hand(t)
        assert isinstance(h, Ellipsoid)
        c = h.centre
        return Capsule((c[0] + 0.3, c[1] + 0.1, c[2]), c, 0.04)

    return at


def held_in_front(z: float = 0.9) -> list[Shape]:
    """A forearm and hand held between the frontal camera and the arm, ``z`` in front of its plane (coming
    from the left): it hides much of the workspace from that camera (a grey region in C-space) and little
    from one looking from the right (``camera.second_view``)."""
    hand = (0.05, 0.40, z)
    return [Capsule((-0.40, 0.25, z), hand, 0.045), Sphere(hand, 0.07)]


PRESETS: dict[str, Callable[[], Scene]] = {
    "occluder": lambda: Scene([*room(), *held_in_front()]),
    "empty": lambda: Scene(room()),
    "beside": lambda: Scene([*room(), *person_beside()]),
    "between": lambda: Scene([*room(), *person_between()]),
    "hand": lambda: Scene(room(), [moving_hand(), moving_forearm()]),
}


def preset(name: str) -> Scene:
    try:
        return PRESETS[name]()
    except KeyError:
        raise ValueError(f"unknown scene {name!r}; choose from {', '.join(PRESETS)}") from None


def spheres_scene(centres: Sequence[Vec], radii: Sequence[float], with_room: bool = False) -> Scene:
    return Scene([*(room() if with_room else []), *(Sphere(c, r) for c, r in zip(centres, radii, strict=True))])
