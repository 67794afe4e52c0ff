"""Things the arm can hit: a spring-mounted force plate and movable obstacles (e.g. a hand).

A rigid pymunk contact has no meaningful force: impulse/dt of one substep scales with 1/dt. A load cell
measures the force in its mount instead, so both bodies here are a mass on a stiff spring + damper and the
reported contact force is that spring + damper force — finite and independent of the substep size. Each
body's mass ignores gravity (the sensor is tared), so the reading is zero when nothing touches it.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pymunk
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

ARM_COLLISION_TYPE = 1  # link i (0-based) has collision type ARM_COLLISION_TYPE + i
FIRST_ENV_COLLISION_TYPE = 10
ARM_CATEGORY = 0b01
ENV_CATEGORY = 0b10
RINGING_MPS = 1e-3  # a sensor body moving faster than this relative to its mount is still ringing


class ForceHistory:
    """(time, force) samples, one per physics substep, for peaks and impulses (∫F dt)."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self._t = array("d")
        self._f = array("d")

    def append(self, t: float, f: float) -> None:
        if self.enabled:
            self._t.append(t)
            self._f.append(f)

    def clear(self) -> None:
        self._t = array("d")
        self._f = array("d")

    def __len__(self) -> int:
        return len(self._t)

    def arrays(self) -> tuple[FloatArray, FloatArray]:
        return np.frombuffer(self._t, dtype=float).copy(), np.frombuffer(self._f, dtype=float).copy()

    def first_time_above(self, threshold_n: float, t_from: float = 0.0) -> float | None:
        """First sample time at or after ``t_from`` with force above ``threshold_n`` (the impact time)."""
        t, f = self.arrays()
        idx = np.flatnonzero((t >= t_from) & (f > threshold_n))
        return float(t[idx[0]]) if idx.size else None

    def peak(self, t0: float = -math.inf, t1: float = math.inf) -> float:
        t, f = self.arrays()
        sel = f[(t >= t0) & (t <= t1)]
        return float(sel.max()) if sel.size else 0.0

    def impulse(self, t0: float, duration_s: float = 3.0) -> float:
        """∫ F dt over [t0, t0 + duration] (trapezoid on the substep samples), in N s."""
        t, f = self.arrays()
        sel = (t >= t0) & (t <= t0 + duration_s)
        if np.count_nonzero(sel) < 2:
            return 0.0
        ts, fs = t[sel], f[sel]
        return float(np.sum(0.5 * (fs[1:] + fs[:-1]) * np.diff(ts)))


@dataclass(frozen=True)
class ForcePlateSpec:
    """Where the plate is: the centre of its contact face at rest and the direction that face looks."""

    position_m: tuple[float, float] = (0.35, 0.45)
    normal_angle_rad: float = math.pi  # outward normal of the face; pi: the face looks along -x
    width_m: float = 0.20
    thickness_m: float = 0.02
    mass_kg: float = 0.2
    stiffness_npm: float | None = None  # None: config plant.force_plate_k_npm
    damping_nspm: float | None = None  # None: config plant.force_plate_c_nspm
    travel_m: float = 0.05  # groove length either side of the rest position
    friction: float = 0.3


@dataclass(frozen=True)
class ObstacleSpec:
    """A circle or capsule the experiments move through its (kinematic) mount.

    With ``stiffness_npm`` set, the shape is a mass on a spring + damper to the mount (defaults: the
    ISO/TS 15066 hand, 0.6 kg and 75 N/mm) and the contact force is the mount force. With ``None`` it is
    rigid and the force is the solver's impulse / substep (fine when quasi-static, meaningless on impact).
    """

    kind: Literal["circle", "capsule"] = "circle"
    radius_m: float = 0.04
    half_length_m: float = 0.0  # capsule: half the distance between its end centres, along body x
    position_m: tuple[float, float] = (0.3, 0.5)
    angle_rad: float = 0.0
    mass_kg: float = 0.6
    stiffness_npm: float | None = 7.5e4
    damping_nspm: float = 50.0
    friction: float = 0.3


def _env_filter() -> pymunk.ShapeFilter:
    return pymunk.ShapeFilter(categories=ENV_CATEGORY, mask=ARM_CATEGORY)


class _Touch:
    """The arm's contact with one body during the last substep (fed by post_solve callbacks)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.touching = False
        self.impulse = pymunk.Vec2d(0.0, 0.0)
        self.link: int | None = None  # 0-based link that touched (the last one, if several)
        self.point: tuple[float, float] | None = None  # world contact point on the link's surface

    def post_solve(self, arbiter: pymunk.Arbiter, space: pymunk.Space, link: Any) -> None:
        self.touching = True
        self.impulse += arbiter.total_impulse  # impulse on the second shape (ours)
        pts = arbiter.contact_point_set.points
        if pts:
            self.link = int(link)
            self.point = (sum(c.point_a.x for c in pts) / len(pts), sum(c.point_a.y for c in pts) / len(pts))


class ForcePlate:
    """A plate on a groove (one translational DOF along its normal) held by a spring + damper."""

    def __init__(self, spec: ForcePlateSpec, k_npm: float, c_nspm: float, gravity_y: float,
                 collision_type: int, record: bool = True) -> None:
        self.spec = spec
        self.k = float(spec.stiffness_npm if spec.stiffness_npm is not None else k_npm)
        self.c = float(spec.damping_nspm if spec.damping_nspm is not None else c_nspm)
        self.collision_type = collision_type
        self.normal = pymunk.Vec2d(math.cos(spec.normal_angle_rad), math.sin(spec.normal_angle_rad))
        self.rest = pymunk.Vec2d(*spec.position_m) - self.normal * (0.5 * spec.thickness_m)  # body centre
        self._gravity_y = gravity_y
        self.history = ForceHistory(record)
        self.touch = _Touch()
        self.force_n = 0.0
        self.body = pymunk.Body(spec.mass_kg, math.inf)
        self.shape = pymunk.Poly.create_box(self.body, (spec.thickness_m, spec.width_m))

    def attach(self, space: pymunk.Space) -> None:
        s = self.spec
        self.body = pymunk.Body(s.mass_kg, math.inf)
        self.body.position = self.rest
        self.body.angle = s.normal_angle_rad
        self.shape = pymunk.Poly.create_box(self.body, (s.thickness_m, s.width_m))
        self.shape.friction = s.friction
        self.shape.elasticity = 0.0
        self.shape.collision_type = self.collision_type
        self.shape.filter = _env_filter()
        n = self.normal
        groove = pymunk.GrooveJoint(space.static_body, self.body, self.rest - n * s.travel_m,
                                    self.rest + n * s.travel_m, (0.0, 0.0))
        space.add(self.body, self.shape, groove)
        self.touch.reset()
        self.history.clear()
        self.force_n = 0.0
        self._d = 0.0  # displacement and its rate, cached from the last substep
        self._v = 0.0
        self._lift = -s.mass_kg * self._gravity_y  # cancels gravity: the load cell is tared
        self._near_bb: pymunk.BB | None = None
        self._near_margin = 0.0

    @property
    def displacement_m(self) -> float:
        """How far the face is pushed in from its rest position (positive = compressed)."""
        p, r, n = self.body.position, self.rest, self.normal
        return -((p.x - r.x) * n.x + (p.y - r.y) * n.y)

    @property
    def velocity_mps(self) -> float:
        v, n = self.body.velocity, self.normal
        return -(v.x * n.x + v.y * n.y)

    def ringing(self) -> bool:
        """Still moving after a contact (keeps the fine substeps until it has settled)."""
        return abs(self._v) > RINGING_MPS

    def spring_omega(self) -> float:
        return math.sqrt(self.k / self.spec.mass_kg)

    def near_bb(self, margin: float) -> pymunk.BB:
        """A box that contains the plate wherever it is on its groove, grown by ``margin``."""
        if self._near_bb is None or self._near_margin != margin:
            bb = self.shape.cache_bb()
            m = margin + self.spec.travel_m
            self._near_bb = pymunk.BB(bb.left - m, bb.bottom - m, bb.right + m, bb.top + m)
            self._near_margin = margin
        return self._near_bb

    def before_step(self) -> None:
        self.touch.reset()
        push = self.k * self._d + self.c * self._v  # back out, along +normal
        self.body.force = (self.normal.x * push, self.normal.y * push + self._lift)

    def after_step(self, t: float, h: float) -> None:
        self._d = self.displacement_m
        self._v = self.velocity_mps
        self.force_n = self.k * self._d + self.c * self._v
        self.history.append(t, self.force_n)


class Obstacle:
    """A movable circle/capsule; move it with ``move_to`` or give its mount a velocity."""

    def __init__(self, spec: ObstacleSpec, gravity_y: float, collision_type: int, record: bool = True) -> None:
        if spec.kind not in ("circle", "capsule"):
            raise ValueError(f"obstacle kind must be 'circle' or 'capsule', got {spec.kind!r}")
        self.spec = spec
        self.collision_type = collision_type
        self.compliant = spec.stiffness_npm is not None
        self._gravity_y = gravity_y
        self.history = ForceHistory(record)
        self.touch = _Touch()
        self.force = pymunk.Vec2d(0.0, 0.0)
        self.mount = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.body = self.mount

    def attach(self, space: pymunk.Space) -> None:
        s = self.spec
        self.mount = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.mount.position = s.position_m
        self.mount.angle = s.angle_rad
        if self.compliant:
            self.body = pymunk.Body(s.mass_kg, math.inf)
            self.body.position = s.position_m
            self.body.angle = s.angle_rad
        else:
            self.body = self.mount
        if s.kind == "circle":
            shape: pymunk.Shape = pymunk.Circle(self.body, s.radius_m)
        else:
            shape = pymunk.Segment(self.body, (-s.half_length_m, 0.0), (s.half_length_m, 0.0), s.radius_m)
        shape.friction = s.friction
        shape.elasticity = 0.0
        shape.collision_type = self.collision_type
        shape.filter = _env_filter()
        self.shape = shape
        space.add(self.mount, *([self.body] if self.compliant else []), shape)
        self.touch.reset()
        self.history.clear()
        self.force = pymunk.Vec2d(0.0, 0.0)

    def move_to(self, position_m: tuple[float, float], velocity_mps: tuple[float, float] = (0.0, 0.0),
                angle_rad: float | None = None) -> None:
        """Place the mount (its velocity feeds the damper and carries it on between calls).

        Out of contact the contact body goes along rigidly, so moving the hand around does not ring its
        spring (no phantom force); in contact it follows through the spring.
        """
        self.mount.position = position_m
        self.mount.velocity = velocity_mps
        if angle_rad is not None:
            self.mount.angle = angle_rad
        self._carry_free_body()

    def set_velocity(self, velocity_mps: tuple[float, float], angular_radps: float = 0.0) -> None:
        self.mount.velocity = velocity_mps
        self.mount.angular_velocity = angular_radps
        self._carry_free_body()

    def _carry_free_body(self) -> None:
        if self.compliant and not self.touch.touching:
            self.body.position = self.mount.position
            self.body.velocity = self.mount.velocity
            self.body.angle = self.mount.angle

    @property
    def position_m(self) -> tuple[float, float]:
        """Where the contact body is (it lags the mount by the spring deflection)."""
        p = self.body.position
        return float(p.x), float(p.y)

    @property
    def force_n(self) -> float:
        return float(self.force.length)

    def spring_omega(self) -> float:
        return math.sqrt((self.spec.stiffness_npm or 0.0) / self.spec.mass_kg)

    def ringing(self) -> bool:
        if not self.compliant:
            return False
        bx, by = self.body.velocity
        mx, my = self.mount.velocity
        return math.sqrt((bx - mx) ** 2 + (by - my) ** 2) > RINGING_MPS  # Vec2d.length of the difference

    def _mount_force_xy(self) -> tuple[float, float]:
        """Force the contact mass pushes into its mount with: k * deflection + c * relative velocity.

        In floats, in the order pymunk's ``Vec2d`` arithmetic takes (so the result is the same to the bit):
        it runs four times per physics micro-step per body, and the ``Vec2d`` temporaries were a third of
        the real-time plant's CPU."""
        k = self.spec.stiffness_npm or 0.0
        c = self.spec.damping_nspm
        bx, by = self.body.position
        mx, my = self.mount.position
        vx, vy = self.body.velocity
        wx, wy = self.mount.velocity
        return (bx - mx) * k + (vx - wx) * c, (by - my) * k + (vy - wy) * c

    def _mount_force(self) -> pymunk.Vec2d:
        return pymunk.Vec2d(*self._mount_force_xy())

    def before_step(self) -> None:
        self.touch.reset()
        if self.compliant:
            self.body.angle = self.mount.angle
            self.body.angular_velocity = self.mount.angular_velocity
            fx, fy = self._mount_force_xy()
            self.body.force = pymunk.Vec2d(-fx + 0.0, -fy + -self.body.mass * self._gravity_y)

    def after_step(self, t: float, h: float) -> None:
        if self.compliant:
            self.force = self._mount_force()
        else:
            self.force = self.touch.impulse / h if self.touch.touching else pymunk.Vec2d(0.0, 0.0)
        self.history.append(t, self.force_n)
