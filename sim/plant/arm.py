"""The simulated SoftArm: a pymunk 3-link arm in the vertical plane driven by antagonistic McKibben muscles.

Same convention as ``controller.control.arm_model``: q = 0 every link straight up (+y), counter-clockwise positive,
relative joint angles; link i's body angle is theta_i = q_1 + ... + q_i. Each physics substep the valves are
advanced, the muscle torque ``MuscleModel.torque(q, p_ag, p_ant)`` of the *actual* pressures at the current
q (which contains the passive stiffness) and the viscous joint damping (∝ P_t) are applied equal and
opposite on the child and parent links, and the space is stepped. See docs/plant.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pymunk
from numpy.typing import ArrayLike, NDArray

from controller.config import Config
from controller.control.actuator import MuscleModel
from controller.control.arm_model import ArmModel
from sim.plant.contact import (
    ARM_CATEGORY,
    ARM_COLLISION_TYPE,
    ENV_CATEGORY,
    FIRST_ENV_COLLISION_TYPE,
    ForceHistory,
    ForcePlate,
    ForcePlateSpec,
    Obstacle,
    ObstacleSpec,
)
from sim.plant.interface import PlantIO
from sim.plant.sensors import SensorChannel, SensorFault, spawn_rngs
from sim.plant.valves import ValveBank

FloatArray = NDArray[np.float64]

N_JOINTS = 3
SOLVER_ITERATIONS = 30
COLLISION_SLOP_M = 1e-4
ARM_GROUP = 1
NEAR_M = 0.01  # refine substeps when a link's bounding box comes this close to a sensor body
MAX_SPRING_OMEGA_H = 0.5  # a sensor spring's omega * (micro)step stays below this (explicit force: stable < 2)
_EPS_COUNT = 1e-6  # substep-count tolerance: float time sums never lose or gain a substep


def _vec3(x: ArrayLike | None, default: float = 0.0) -> FloatArray:
    if x is None:
        return np.full(N_JOINTS, default)
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (N_JOINTS,) or not np.all(np.isfinite(a)):
        raise ValueError(f"expected {N_JOINTS} finite values, got {x!r}")
    return a


class SoftArmPlant:
    """The plant the simulated boards talk to (implements ``sim.plant.interface.PlantIO``) plus test hooks.

    ``p0_bar`` gives the initial muscle pressures, either one (p_ag, p_ant) pair for every joint or a 3 x 2
    array; by default both muscles of every joint hold P_t,max / 2 (the arm starts stiff, at rest).
    ``force_plate`` adds the spring-mounted force sensor (True: the default placement).
    """

    def __init__(self, config: Config, seed: int | None = None, *, q0: ArrayLike | None = None,
                 qd0: ArrayLike | None = None, p0_bar: ArrayLike | None = None,
                 force_plate: ForcePlateSpec | bool | None = None, record_history: bool = True,
                 contact_refine: int = 5) -> None:
        self.config = config
        self.arm = ArmModel.from_config(config.robot)
        self.muscles = MuscleModel.from_config(config.muscles, config.pressure)
        self.seed = config.plant.seed if seed is None else int(seed)
        self.rate_hz = float(config.plant.physics_rate_hz)
        self.substep_s = 1.0 / self.rate_hz
        self._record = record_history
        if not 1 <= contact_refine <= 50:
            raise ValueError(f"contact_refine must be in [1, 50], got {contact_refine}")
        self.contact_refine = int(contact_refine)
        self._damping_per_bar = np.array(config.robot.damping_max_nms, dtype=float) / config.pressure.pt_max_bar
        self._q0 = self._within_limits(_vec3(q0))
        self._qd0 = _vec3(qd0)
        half = config.pressure.pt_max_bar / 2.0
        p0 = np.full((N_JOINTS, 2), half) if p0_bar is None else np.asarray(p0_bar, dtype=float)
        self._p0 = np.broadcast_to(p0, (N_JOINTS, 2)).astype(float)
        plate_spec = force_plate if isinstance(force_plate, ForcePlateSpec) else ForcePlateSpec()
        self.plate: ForcePlate | None = None
        if force_plate:
            self.plate = ForcePlate(plate_spec, config.plant.force_plate_k_npm, config.plant.force_plate_c_nspm,
                                    -config.robot.gravity_mps2, FIRST_ENV_COLLISION_TYPE, record_history)
        self._obstacle_specs: list[Obstacle] = []
        # Hold-rig gains (tests): stiff but stable at this substep for each link's own inertia about its joint.
        w = 0.25 / self.substep_s
        inertia = self.arm.masses * self.arm.lengths ** 2 / 3.0
        self._hold_k = w * w * inertia
        self._hold_d = 2.0 * 0.7 * np.sqrt(self._hold_k * inertia)
        self._build()

    # ----------------------------------------------------------------------------------------- construction
    def _build(self) -> None:
        cfg = self.config
        space = pymunk.Space()
        space.gravity = (0.0, -cfg.robot.gravity_mps2)
        space.iterations = SOLVER_ITERATIONS
        space.collision_slop = COLLISION_SLOP_M
        self.space = space
        arm_filter = pymunk.ShapeFilter(group=ARM_GROUP, categories=ARM_CATEGORY, mask=ENV_CATEGORY)
        self._arm_query = pymunk.ShapeFilter(mask=ARM_CATEGORY)  # a query that sees only the links
        self.bodies: list[pymunk.Body] = []
        self.shapes: list[pymunk.Shape] = []
        parent = space.static_body
        joints = self.arm.joint_positions(np.zeros(N_JOINTS))
        for i in range(N_JOINTS):
            length, mass, width = self.arm.lengths[i], self.arm.masses[i], self.arm.widths[i]
            a, b = (0.0, -length / 2.0), (0.0, length / 2.0)
            body = pymunk.Body(float(mass), pymunk.moment_for_segment(float(mass), a, b, width / 2.0))
            body.position = tuple(0.5 * (joints[i] + joints[i + 1]))
            shape = pymunk.Segment(body, a, b, width / 2.0)
            shape.filter = arm_filter
            shape.collision_type = ARM_COLLISION_TYPE + i
            shape.friction = 0.5
            shape.elasticity = 0.0
            lim = float(self.arm.limits[i])
            space.add(body, shape, pymunk.PivotJoint(parent, body, tuple(joints[i])),
                      pymunk.RotaryLimitJoint(parent, body, -lim, lim))
            self.bodies.append(body)
            self.shapes.append(shape)
            parent = body
        self._valves = ValveBank(N_JOINTS, cfg.plant.valve_lag_s, cfg.plant.valve_dead_time_s,
                                 cfg.pressure.p_max_bar, self._p0)
        rngs = spawn_rngs(self.seed, 3 * N_JOINTS)
        res = 2.0 * math.pi / cfg.plant.encoder_counts_per_rev
        self._encoders = [SensorChannel(rngs[j], 0.0, res) for j in range(N_JOINTS)]
        self._psensors = [[SensorChannel(rngs[N_JOINTS + 2 * j + m], cfg.plant.pressure_noise_bar)
                           for m in range(2)] for j in range(N_JOINTS)]
        self._t = 0.0
        self._t_comp = 0.0
        self._n = 0
        self.refined_substeps = 0  # substeps run in contact_refine parts (impacts, near contact)
        self._ext = np.zeros(N_JOINTS)
        self._hold_target: list[float | None] = [None] * N_JOINTS
        self._holding = False
        self._hold_rate = np.zeros(N_JOINTS)
        self._hold_tau = np.zeros(N_JOINTS)
        next_type = FIRST_ENV_COLLISION_TYPE
        if self.plate is not None:
            self.plate.collision_type = next_type
            self._attach(self.plate)
            next_type += 1
        for ob in self._obstacle_specs:
            ob.collision_type = next_type
            self._attach(ob)
            next_type += 1
        self._next_type = next_type
        self.set_state(self._q0, self._qd0)

    def _within_limits(self, q: FloatArray) -> FloatArray:
        if not self.arm.within_limits(q):
            raise ValueError(f"q = {q.tolist()} is outside the joint limits +-{self.arm.limits.tolist()} rad")
        return q

    def _attach(self, thing: ForcePlate | Obstacle) -> None:
        thing.attach(self.space)
        for i in range(N_JOINTS):
            self.space.on_collision(ARM_COLLISION_TYPE + i, thing.collision_type, post_solve=thing.touch.post_solve,
                                    data=i)

    @property
    def _sensors_present(self) -> bool:
        return self.plate is not None or any(ob.compliant for ob in self._obstacle_specs)

    def add_obstacle(self, spec: ObstacleSpec) -> Obstacle:
        """A movable obstacle (e.g. a simulated hand); it survives ``reset`` (back at its spec pose)."""
        ob = Obstacle(spec, self.space.gravity.y, self._next_type, self._record)
        self._next_type += 1
        self._obstacle_specs.append(ob)
        self._attach(ob)
        return ob

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        return tuple(self._obstacle_specs)

    def reset(self, q0: ArrayLike | None = None, qd0: ArrayLike | None = None) -> None:
        """Back to time 0: initial (or given) state and pressures, no faults, fresh noise streams, no history."""
        if q0 is not None:
            self._q0 = self._within_limits(_vec3(q0))
        if qd0 is not None:
            self._qd0 = _vec3(qd0)
        self._build()

    # ------------------------------------------------------------------------------------------ PlantIO
    @property
    def time(self) -> float:
        return self._t

    def set_valve_command(self, joint: int, p_ag_bar: float, p_ant_bar: float) -> None:
        self._valves.command(self._t, joint, p_ag_bar, p_ant_bar)

    def _since_substep(self) -> float:
        """How far ``time`` is past the last whole substep (0 in lock-step, where steps are whole periods)."""
        span = self._t - self._n * self.substep_s
        return span if span > 1e-9 else 0.0

    def read_encoders(self) -> tuple[float, float, float]:
        """The angles at ``time``: in real time a SYNC arrives between substeps, and a real encoder latches
        its counters then, not at the last substep (extrapolated along q̇: error ½ q̈ h², < 1e-6 rad)."""
        q = self.q
        span = self._since_substep()
        if span:
            q = q + self.qd * span
        return (self._encoders[0].read(q[0]), self._encoders[1].read(q[1]), self._encoders[2].read(q[2]))

    def read_pressures(self, joint: int) -> tuple[float, float]:
        """The pressures at ``time`` (the valve lag carried on past the last substep, as for the encoders)."""
        span = self._since_substep()
        p = self._valves.pressure_ahead(joint, span) if span else self._valves.pressure[joint]
        return self._psensors[joint][0].read(float(p[0])), self._psensors[joint][1].read(float(p[1]))

    def step(self, dt: float) -> None:
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be finite and >= 0, got {dt}")
        # Compensated sum, so that many small steps add up to exactly the simulated time asked for.
        y = dt - self._t_comp
        t = self._t + y
        self._t_comp = (t - self._t) - y
        self._t = t
        target = math.floor(self._t * self.rate_hz + _EPS_COUNT)
        while self._n < target:
            self._substep()

    # ------------------------------------------------------------------------------------------ physics
    def _refine_factor(self) -> int:
        """Parts to split this substep into: ``contact_refine`` while a sensor body is moving (impact,
        ringing) or a link is about to touch it; in a resting contact only what keeps its spring stable."""
        things: list[ForcePlate | Obstacle] = [self.plate] if self.plate is not None else []
        things += [ob for ob in self._obstacle_specs if ob.compliant]
        parts = 1
        for thing in things:
            stable = math.ceil(self.substep_s * thing.spring_omega() / MAX_SPRING_OMEGA_H - 1e-9)
            if thing.ringing():
                parts = max(parts, self.contact_refine, stable)
                continue
            if thing.touch.touching:
                parts = max(parts, stable)
                continue
            if isinstance(thing, ForcePlate):
                grown = thing.near_bb(NEAR_M)
            else:
                bb = thing.shape.bb
                grown = pymunk.BB(bb.left - NEAR_M, bb.bottom - NEAR_M, bb.right + NEAR_M, bb.top + NEAR_M)
            if self.space.bb_query(grown, self._arm_query):
                parts = max(parts, self.contact_refine, stable)
        return parts

    def _substep(self) -> None:
        h = self.substep_s
        t0 = self._n * h
        r = self._refine_factor() if self._sensors_present else 1
        if r > 1:
            self.refined_substeps += 1
            for k in range(r):
                self._micro_step(t0 + k * h / r, t0 + (k + 1) * h / r)
        else:
            self._micro_step(t0, t0 + h)
        self._n += 1

    def _micro_step(self, t0: float, t1: float) -> None:
        self._valves.advance(t0, t1)
        b0, b1, b2 = self.bodies
        a0, a1, a2 = b0.angle, b1.angle, b2.angle
        w0, w1, w2 = b0.angular_velocity, b1.angular_velocity, b2.angular_velocity
        q = np.array((a0, a1 - a0, a2 - a1))
        qd = np.array((w0, w1 - w0, w2 - w1))
        p = self._valves.pressure
        tau = self.muscles.torque(q, p[:, 0], p[:, 1])
        tau -= self._damping_per_bar * (p[:, 0] + p[:, 1]) * qd
        tau += self._ext
        if self._holding:
            tau += self._hold_torque(q, qd, t1 - t0)
        t_0, t_1, t_2 = float(tau[0]), float(tau[1]), float(tau[2])
        b0.torque = t_0 - t_1  # link 1's parent is the static base: its reaction goes nowhere
        b1.torque = t_1 - t_2
        b2.torque = t_2
        if self.plate is not None:
            self.plate.before_step()
        for ob in self._obstacle_specs:
            ob.before_step()
        self.space.step(t1 - t0)
        if self.plate is not None:
            self.plate.after_step(t1, t1 - t0)
        for ob in self._obstacle_specs:
            ob.after_step(t1, t1 - t0)

    def _hold_torque(self, q: FloatArray, qd: FloatArray, h: float) -> FloatArray:
        tau = np.zeros(N_JOINTS)
        for j, target in enumerate(self._hold_target):
            if target is None:
                continue
            tau[j] = -self._hold_k[j] * (q[j] - target) - self._hold_d[j] * (qd[j] - self._hold_rate[j])
            self._hold_target[j] = target + self._hold_rate[j] * h
        self._hold_tau = tau
        return tau

    # --------------------------------------------------------------------------------------- state access
    @property
    def physics_time(self) -> float:
        """Time the physics has reached (whole substeps); ``time`` minus less than one substep."""
        return self._n * self.substep_s

    @property
    def q(self) -> FloatArray:
        a = [b.angle for b in self.bodies]
        return np.array((a[0], a[1] - a[0], a[2] - a[1]))

    @property
    def qd(self) -> FloatArray:
        w = [b.angular_velocity for b in self.bodies]
        return np.array((w[0], w[1] - w[0], w[2] - w[1]))

    @property
    def pressures(self) -> FloatArray:
        """Actual muscle pressures (bar), 3 x 2 (agonist, antagonist): the valves' lagged output."""
        return self._valves.pressure.copy()

    @property
    def setpoints(self) -> FloatArray:
        """The newest (clipped) valve setpoints, 3 x 2, before dead time and lag."""
        return self._valves.setpoint.copy()

    def set_pressures(self, p_bar: ArrayLike) -> None:
        """Fill the muscles at once (no lag, setpoints too): a 3 x 2 array or one (p_ag, p_ant) pair."""
        self._valves.fill(np.broadcast_to(np.asarray(p_bar, dtype=float), (N_JOINTS, 2)))

    @property
    def total_pressure(self) -> FloatArray:
        p = self._valves.pressure
        return p[:, 0] + p[:, 1]

    @property
    def muscle_torque(self) -> FloatArray:
        p = self._valves.pressure
        return self.muscles.torque(self.q, p[:, 0], p[:, 1])

    @property
    def damping_torque(self) -> FloatArray:
        return -self._damping_per_bar * self.total_pressure * self.qd

    @property
    def damping_coefficient(self) -> FloatArray:
        """Joint damping now (Nms/rad): damping_max * P_t / P_t,max."""
        return self._damping_per_bar * self.total_pressure

    @property
    def contact_force_n(self) -> float:
        """Force-plate reading (N, compression positive; 0 without a plate)."""
        return self.plate.force_n if self.plate is not None else 0.0

    @property
    def contact_history(self) -> ForceHistory | None:
        return self.plate.history if self.plate is not None else None

    def joint_positions(self) -> FloatArray:
        """(4, 2) joint and tip positions of the simulated bodies (includes pymunk's joint drift)."""
        pts = [b.local_to_world((0.0, -length / 2.0)) for b, length in zip(self.bodies, self.arm.lengths,
                                                                            strict=True)]
        b, length = self.bodies[-1], self.arm.lengths[-1]
        pts.append(b.local_to_world((0.0, length / 2.0)))
        return np.array([(p.x, p.y) for p in pts])

    def set_state(self, q: ArrayLike, qd: ArrayLike | None = None) -> None:
        """Put the arm at joint angles ``q`` with joint rates ``qd`` (constraint-consistent body states)."""
        qv, qdv = _vec3(q), _vec3(qd)
        theta, omega = np.cumsum(qv), np.cumsum(qdv)
        centres = self.arm.link_centres(qv)
        for i, body in enumerate(self.bodies):
            body.position = tuple(centres[i])
            body.angle = float(theta[i])
            body.angular_velocity = float(omega[i])
            body.velocity = tuple(self.arm.point_jacobian(qv, i, 0.5) @ qdv)

    # -------------------------------------------------------------------------------------- test/experiment
    def set_external_torque(self, tau_nm: ArrayLike) -> None:
        """Extra joint torques (Nm), applied equal and opposite each substep until changed."""
        self._ext = _vec3(tau_nm)

    def hold_joints(self, targets: Sequence[float | None], rates: ArrayLike | None = None) -> None:
        """Test rig: a stiff PD hold on the joints with a target (None frees a joint); ``rates`` moves them.

        The hold's torque (``hold_torque``) is what a torque sensor in the rig would read.
        """
        if len(targets) != N_JOINTS:
            raise ValueError(f"expected {N_JOINTS} targets")
        self._hold_target = [None if t is None else float(t) for t in targets]
        self._holding = any(t is not None for t in self._hold_target)
        self._hold_rate = _vec3(rates)
        self._hold_tau = np.zeros(N_JOINTS)

    @property
    def hold_torque(self) -> FloatArray:
        """Torque the hold rig applied to each joint in the last substep (Nm)."""
        return self._hold_tau.copy()

    def set_encoder_fault(self, joint: int, fault: SensorFault | None) -> None:
        self._encoders[joint].set_fault(fault, float(self.q[joint]))

    def set_pressure_fault(self, joint: int, muscle: int, fault: SensorFault | None) -> None:
        """``muscle`` 0 = agonist, 1 = antagonist; ``None`` clears the fault."""
        self._psensors[joint][muscle].set_fault(fault, float(self._valves.pressure[joint, muscle]))

    def clear_faults(self) -> None:
        for j in range(N_JOINTS):
            self.set_encoder_fault(j, None)
            for m in range(2):
                self.set_pressure_fault(j, m, None)

    @property
    def encoder_resolution_rad(self) -> float:
        return 2.0 * math.pi / self.config.plant.encoder_counts_per_rev


def as_plant_io(plant: SoftArmPlant) -> PlantIO:
    """The boards' view of the plant (and mypy's proof that SoftArmPlant implements PlantIO)."""
    return plant
