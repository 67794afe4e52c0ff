"""The controller service: boards, estimator, supervisor, control, stiffness, telemetry, one loop body.

:meth:`ControllerService.cycle` is the whole per-cycle work, handed ``now`` by its driver — the
:class:`~controller.service.loop.FixedRateLoop` on wall-clock time (:meth:`run_realtime`) or the lock-step runner
on simulated time (``sim/runners/lockstep.py``). Each cycle: SYNC (first, on the cycle's deadline, so the boards
sample at the timer's instant, not after a compute of varying length) → poll boards (feedback answering the
previous SYNC; late replies are counted and not used) → estimate q, qd at the SYNC's sampling instant → apply
queued commands → supervisor → (running) reference, tau_C = Arimoto, F_R = C-Force(snapshot), tau = tau_C + F_R,
P_t = stiffness(qd, F_R), setpoints = MuscleModel.command(q, tau, P_t); (otherwise) the safe pressures →
send setpoints → every ``zenoh.telemetry_decimation`` cycles a sample into the drop-oldest queue.
:meth:`ControllerService.stop_bus` is the clean stop (safe setpoints + NMT STOP), run right after the last cycle.

Plug-ins, each a plain reference the loop reads every cycle (swap it from any thread):
``cforce`` (``controller.cforce.CForce``), ``stiffness`` (``StiffnessPolicy``), ``perception`` (anything with
``latest() -> CObstacleSnapshot | None``, or None; with a ``vision_stale(now) -> bool`` too, the service
falls back while it is True: F_R = 0, P_t from V-VST, the reference's speed limit times
``perception.stale_speed_scale`` — docs/supervisor.md).

Progress watch: no progress toward the target for ``control.stall_timeout_s`` while F_R != 0 sets
``stalled`` to "balance" (repulsion balances the attractor) or "boundary" (pushed against a joint limit),
the paper's two undesired equilibria; reported in telemetry and status, cleared by progress or a new move.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from controller.cforce.base import CForce, NoCForce, force_limits
from controller.config import Config
from controller.control.actuator import MuscleModel
from controller.control.arimoto import ArimotoController
from controller.control.arm_model import ArmModel
from controller.control.estimator import JointEstimator
from controller.control.trajectory import PointToPoint
from controller.perception.cobstacle import CObstacleSnapshot
from controller.perception.shm import QHistory, q_history_for
from controller.safety.blind_guard import (
    APPROACH_HISTORY_S,
    RETRACT_LEAD_RAD,
    BlindContact,
    Retreat,
    holding_pt,
    occupied_at,
    remembered_bodies,
    tracker_says_approaching,
)
from controller.safety.bus_plausibility import BusPlausibility
from controller.safety.contact import ContactEvent
from controller.safety.layer import SafetyLayer
from controller.safety.plausibility import MotionCheck
from controller.safety.reference_hold import ReferenceHold, SaturationWatch
from controller.safety.stiffness import ConstantStiffness, StiffnessPolicy, make_stiffness_policy
from controller.safety.vision_fallback import AwayGate, FallbackParams, VisionFallback
from controller.service.boards_layout import layout_from_config
from controller.service.commands import Command, reply_payload
from controller.service.degrade import LoopDegrade
from controller.service.flight_recorder import ServiceTap
from controller.service.loop import LoopStats
from controller.service.phases import CyclePhases
from controller.service.supervisor import Health, State, Supervisor, SupervisorLimits
from controller.service.telemetry import DropOldestQueue, StateSample, body_fields
from drivers.can import BoardLink, BoardState, NmtCommand
from drivers.can.protocol import STATUS_SENSOR_FAULT

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]
NMT_RETRY_S = 0.25  # while waiting for boards, NMT START is repeated this often
NEAR_LIMIT_RAD = 0.03  # a stall this close to a joint limit is the 'boundary' equilibrium


class SnapshotSource(Protocol):
    def latest(self) -> CObstacleSnapshot | None: ...


@dataclass
class ReplySlot:
    """Filled by the loop when it has applied (or refused) a command; a query handler may wait on it."""

    event: threading.Event = field(default_factory=threading.Event)
    ok: bool = False
    reason: str = ""
    state: str = ""
    #: taken (never waited for) by whichever comes first: the loop applying the command, or the query's
    #: time-out answering "not applied" — so a command reported as not applied is never applied later
    claim: threading.Lock = field(default_factory=threading.Lock)


class CycleRecorder:
    """Preallocated per-cycle arrays for lock-step runs and the demo (not used by the production loop)."""

    FIELDS = ("q", "qd", "q_ref", "q_target", "tau_c", "f_r", "tau", "tau_achieved", "p_cmd_ag", "p_cmd_ant",
              "p_meas_ag", "p_meas_ant", "pt", "residual")

    def __init__(self, capacity: int, n: int = 3) -> None:
        self.capacity = capacity
        self.n = 0
        self.t = np.zeros(capacity)
        self.state = np.zeros(capacity, dtype=np.int8)
        self.data = {f: np.zeros((capacity, n)) for f in self.FIELDS}

    def record(self, t: float, state: int, values: dict[str, FloatArray]) -> None:
        if self.n >= self.capacity:
            return
        i = self.n
        self.t[i] = t
        self.state[i] = state
        for f, arr in self.data.items():
            arr[i] = values[f]
        self.n += 1

    def series(self, name: str) -> FloatArray:
        return self.t[: self.n] if name == "t" else self.data[name][: self.n]


STATE_CODES = {s: i for i, s in enumerate(State)}
_BOARD_STATES = {int(s): s.name for s in BoardState}


def board_state_name(state: int | None) -> str | None:
    """A heartbeat's state byte by name; a byte the protocol does not define (a valid CRC can carry any)
    is shown as ``UNDEFINED_0x42`` instead of raising in the status query."""
    if state is None:
        return None
    return _BOARD_STATES.get(state, f"UNDEFINED_0x{state & 0xFF:02x}")


class ControllerService:
    def __init__(self, cfg: Config, bus: Any, *, cforce: CForce | None = None,
                 stiffness: StiffnessPolicy | None = None, perception: SnapshotSource | None = None,
                 rate_hz: float | None = None, recorder: CycleRecorder | None = None) -> None:
        self.cfg = cfg
        self.rate_hz = float(rate_hz or cfg.loop.rate_hz)
        self.period = 1.0 / self.rate_hz
        self.layout = layout_from_config(cfg)
        self.link = BoardLink(bus, self.layout)
        self.arm = ArmModel.from_config(cfg.robot)
        self.muscles = MuscleModel.from_config(cfg.muscles, cfg.pressure)
        n = self.arm.n
        c = cfg.control
        self.estimator = JointEstimator(n, c.velocity_filter_hz)
        self.trajectory = PointToPoint(c.max_velocity_radps, c.max_accel_radps2)
        self.controller = ArimotoController(self.arm, c.kp_nm_per_rad, c.kd_nms_per_rad)
        self.supervisor = Supervisor(SupervisorLimits(
            feedback_timeout_s=self.layout.feedback_timeout_s, joint_limits=self.arm.limits,
            overrun_fault_count=cfg.loop.overrun_fault_count))
        if cforce is None:  # no perception: the free-motion controller alone; with one: the configured method
            from controller.cforce import make_cforce

            cforce = make_cforce(cfg.cforce, cells_per_axis=cfg.perception.grid) if perception is not None \
                else NoCForce()
        self.cforce: CForce = cforce
        self.stiffness: StiffnessPolicy = stiffness if stiffness is not None else \
            make_stiffness_policy(cfg.stiffness, cfg.pressure.pt_max_bar, self.period)
        self.perception: SnapshotSource | None = perception
        # vision-stale fallback (any source with vision_stale(now)); the reference's nominal speed limits
        self.vision_stale = False
        self.vision_events: deque[tuple[float, bool]] = deque(maxlen=32)  # the latest changes
        self.vision_lost_count = 0  # every loss once vision was up (the deque keeps only the latest)
        self._vision_was_up = False  # a frame was mapped once: stale before that is the start-up wait, no loss
        self.speed_scale = 1.0
        self._vmax0 = self.trajectory.vmax.copy()
        self._fallback: StiffnessPolicy = make_stiffness_policy(replace(cfg.stiffness, policy="v_vst"),
                                                                cfg.pressure.pt_max_bar, self.period)
        self._snap: CObstacleSnapshot | None = None
        # vision lost: remembered, grown map + protective stop; held off by a body: the reference holds
        pc = cfg.perception
        self.fallback = VisionFallback(self.arm, FallbackParams(pc.fallback_human_speed_mps, pc.fallback_growth_max_m,
                                                                pc.fallback_hold, pc.fallback_stiffness_pct,
                                                                pc.fallback_growth_clear_m))
        self._blind_policy: StiffnessPolicy = ConstantStiffness(cfg.pressure.pt_max_bar, pc.fallback_stiffness_pct,
                                                                name="fallback_low")
        self.hold = ReferenceHold(n, c.hold_yield_rad)
        self.away = AwayGate(c.hold_resume_s)
        sc = cfg.safety  # vision lost: sensitive contact detection that floats the arm; retreat from approachers
        self.blind_contact = BlindContact(self.arm, self.muscles, cfg.robot.damping_max_nms, cfg.pressure.pt_max_bar,
                                          sc.observer_gain_per_s, sc.contact_threshold_nm, sc.contact_release_ratio,
                                          pc.fallback_contact_scale, sc.contact_limit_margin_rad) \
            if pc.fallback_contact else None
        self.retreat = Retreat(self.arm, c.max_velocity_radps, pc.fallback_growth_max_m, self.fallback.levers) \
            if pc.fallback_retreat or pc.fallback_retract_m > 0.0 or pc.fallback_clear_m > 0.0 else None
        self._snap_history: deque[CObstacleSnapshot] = deque(maxlen=16)  # the last ~0.3 s of camera maps
        self._kd = np.asarray(c.kd_nms_per_rad[:n], dtype=float)  # the blind float's damping
        self.sat_watch = SaturationWatch(force_limits(cfg.cforce.max_force_nm, n).tolist(), c.hold_no_progress_s,
                                         c.hold_resume_s, c.stall_progress_rad)
        # progress watch (stall detection)
        self.stalled = ""
        self.stall_since = math.nan
        self._best_err = math.inf
        self._progress_t = 0.0
        self._near_limit = (self.arm.limits - NEAR_LIMIT_RAD).tolist()
        self._acting = False  # F_R != 0 in the previous cycle
        self._q_att = np.zeros(n)  # the leashed attractor point
        self.stats = LoopStats(self.rate_hz)
        self.phases = CyclePhases()
        self.degrade = LoopDegrade(cfg.loop.degrade_overruns, cfg.loop.degrade_window_s)
        self.stats.phases = self.phases
        self.recorder = recorder
        self.flight: ServiceTap | None = None  # the flight recorder tap, set by run_service (never lock-step)
        # real time: the clock read just before the SYNC goes out, so a stall between the cycle's wake-up and
        # the SYNC does not stamp the encoder sample too early (the contact observer differences momentum on
        # these stamps); None (lock-step): the cycle's time
        self.sync_clock: Callable[[], float] | None = None
        # ~1 s of (t, q) so perception can self-filter at a frame's capture time (joint_state_at); run_service
        # swaps in a shared-memory ring when perception runs in its own process
        self.q_history: QHistory = q_history_for(self.rate_hz, n, shared=False)
        # queues between the loop and the non-real-time world
        self.commands: deque[tuple[Command, ReplySlot | None]] = deque(maxlen=64)
        self.telemetry: DropOldestQueue[StateSample] = DropOldestQueue(cfg.zenoh.telemetry_queue)
        self.replies: DropOldestQueue[bytes] = DropOldestQueue(64)
        self.decimation = cfg.zenoh.telemetry_decimation
        # working state
        self.health = Health(q=np.zeros(n))
        self.safe_ag = np.array([v.safe_pressure_bar[0] for v in self.layout.valve_by_joint])
        self.safe_ant = np.array([v.safe_pressure_bar[1] for v in self.layout.valve_by_joint])
        self.p_cmd_ag = self.safe_ag.copy()
        self.p_cmd_ant = self.safe_ant.copy()
        self.p_meas_ag = np.full(n, np.nan)
        self.p_meas_ant = np.full(n, np.nan)
        self.tau_c = np.zeros(n)
        self.f_r = np.zeros(n)
        self.tau = np.zeros(n)
        self._damp_beta = cfg.control.cforce_damping
        self._damp_w = [math.sqrt(k) for k in cfg.control.kd_nms_per_rad[:n]] if self._damp_beta > 0.0 else None
        self._force_lim = force_limits(cfg.cforce.max_force_nm, n).tolist()
        # contact detection and reaction, SSM, PFL, pre-emptive softening (controller/safety/layer.py)
        self.safety = SafetyLayer(cfg, self.arm, self.muscles, self.period)
        self.motion_check = MotionCheck(n, c.motion_check_s, c.motion_check_error_rad, c.motion_check_rad)
        self._implausible = ""
        self.bus_check = BusPlausibility(cfg.robot.max_joint_speed_radps, self.period, cfg.pressure.sensor_range_bar,
                                         STATUS_SENSOR_FAULT)
        self._bus_implausible = ""
        self.tau_achieved = np.zeros(n)
        self.pt = self.safe_ag + self.safe_ant
        self.saturated = 0
        self.cycle_count = 0
        self.seq = 0
        self.cobstacle_age = math.nan
        self._nmt_due = -math.inf
        self._syncing = False  # SYNC opens every cycle once the supervisor left INIT
        self.bus_stopped = False
        self._fault_frames_seen = 0
        self._names = {v.node_id: f"valve_j{v.joint + 1}" for v in self.layout.valve}
        self._names[self.layout.encoder_node_id] = "encoder"

    # ------------------------------------------------------------------ commands (any thread)
    def submit(self, cmd: Command, slot: ReplySlot | None = None) -> None:
        """Queue a validated command for the loop; it applies it at the start of its next cycle."""
        if cmd.op == "stiffness":  # build the policy object here, off the loop thread
            s = self.cfg.stiffness
            s = replace(s, policy=cmd.args["policy"], constant_pct=cmd.args.get("pct", s.constant_pct))
            cmd = Command(cmd.op, {**cmd.args, "policy_obj": make_stiffness_policy(
                s, self.cfg.pressure.pt_max_bar, self.period)}, cmd.id)
        self.commands.append((cmd, slot))

    def move_to(self, q: FloatArray | list[float] | tuple[float, ...]) -> None:
        """In-process convenience (lock-step runs): a move command without Zenoh/validation."""
        self.submit(Command("move", {"q": np.asarray(q, dtype=float)}))

    def _apply(self, cmd: Command, now: float) -> tuple[bool, str]:
        sup = self.supervisor
        if cmd.op == "move":
            ok, why = sup.request_start()
            if ok:
                if sup.state == State.READY:
                    self.trajectory.hold(self.estimator.q, now)
                elif self.hold.active:  # the new segment starts where the arm is held, not where q_ref ran on
                    self.trajectory.hold(self.hold.q, now)
                self.safety.operator_move()  # a new move takes over from a contact reaction
                if self.hold.reason in ("saturated", "no_progress"):  # a new target: the operator's new intent
                    self.hold.clear()
                    self.sat_watch.reset(now)
                self.trajectory.move_to(cmd.args["q"], now)
                self._best_err, self._progress_t, self.stalled = math.inf, now, ""
            return ok, why
        if cmd.op == "stop":
            return sup.request_stop(now)
        if cmd.op == "reset":
            ok, why = sup.request_reset(now)
            if ok:
                self._nmt_due = -math.inf
                self.cforce.reset()
            return ok, why
        if cmd.op == "stiffness":
            self.stiffness = cmd.args["policy_obj"]
            return True, ""
        if cmd.op == "release":
            if not self.fallback.release():
                return False, "nothing to release: vision is not lost (or already released)"
            if self.hold.reason == "vision_lost":
                self._resume(now, "vision lost: released by the operator, moving on the last map as seen")
            else:
                self.supervisor.note(now, "vision lost: released by the operator, moving on the last map as seen")
            return True, ""
        if cmd.op == "resume":
            return self.safety.request_resume()
        return False, f"unknown command {cmd.op!r}"

    def stop_bus(self) -> None:
        """The clean stop, on the loop's thread right after its last cycle (before any board's watchdog
        can run out): every board's safe pressures, then NMT STOP. Idempotent."""
        if not self.bus_stopped:
            self.bus_stopped = True
            self.link.send_safe_stop()

    # ------------------------------------------------------------------ the loop body
    def _fill_health(self, now: float) -> None:
        link, h = self.link, self.health
        # one pass over the boards (was: all(), BoardLink.all_operational(), a loop): same results
        seen = operational = True
        faulted = lost = ""
        for node, b in link.boards.items():
            st = b.state
            if st is None:
                seen = False
            if not (b.alive and st == BoardState.OPERATIONAL):
                operational = False
            if st == BoardState.FAULT:
                faulted = self._names.get(node, str(node))
            if st is not None and not b.alive:
                lost = self._names.get(node, str(node))
        h.boards_seen, h.boards_operational, h.faulted_board, h.heartbeat_lost = seen, operational, faulted, lost
        nf = link.counters["fault_frames"]
        if nf != self._fault_frames_seen:
            self._fault_frames_seen = nf
            ev = link.faults[-1] if link.faults else None
            if ev is not None and self.supervisor.state in (State.READY, State.RUNNING):
                h.faulted_board = f"{self._names.get(ev.node_id, ev.node_id)} (EMCY error 0x{ev.error_code:02x})"
        bh = link.health
        if not bh.ok:  # bus-off from an error frame, or the interface's own state (e.g. ERROR on PCAN/Kvaser)
            h.faulted_board = "bus (bus-off)" if bh.bus_off else f"bus (interface state {bh.interface_state})"
        h.encoder_age_s = link.encoder_age(now)
        age = -math.inf
        for j in range(len(link.pressure)):
            a = link.pressure_age(j, now)
            if a > age:
                age = a
        h.pressure_age_s = age
        h.consecutive_overruns = self.stats.consecutive_overruns
        h.implausible = self._implausible
        h.bus_implausible = self._bus_implausible

    def cycle(self, now: float) -> None:
        link = self.link
        ph = self.phases
        ph.begin()
        if self._syncing:
            link.send_sync(now if self.sync_clock is None else self.sync_clock())
        ph.mark(0)  # sync
        link.poll(now)
        enc = link.encoder
        if enc is not None:
            st = enc.sample_time
            self.estimator.update(enc.q, st if st == st else enc.rx_time)
        for j, pr in enumerate(link.pressure):
            if pr is not None:
                self.p_meas_ag[j], self.p_meas_ant[j] = pr.p_ag_bar, pr.p_ant_bar
        self._bus_implausible = self.bus_check.update(enc, link.pressure)
        ph.mark(1)  # poll: receive, decode, estimate, bus plausibility
        self._fill_health(now)
        self.health.q[:] = self.estimator.q
        while self.commands:
            cmd, slot = self.commands.popleft()
            if slot is not None and not slot.claim.acquire(blocking=False):
                continue  # its query timed out and was answered "not applied": it stays not applied
            ok, why = self._apply(cmd, now)
            state = self.supervisor.state.value
            if slot is not None:
                slot.ok, slot.reason, slot.state = ok, why, state
                slot.event.set()
            self.replies.put(reply_payload(cmd.op, ok, why, cmd.id, state))
        if self.perception is not None:
            self._watch_vision(now)
        self._watch_loop(now)
        sup = self.supervisor
        state = sup.step(self.health, now)
        if state == State.WAITING_FOR_BOARDS and now >= self._nmt_due:
            self._nmt_due = now + NMT_RETRY_S
            link.send_nmt(NmtCommand.START)
        ph.mark(2)  # supervise: health, commands, vision, supervisor
        if state == State.RUNNING:
            self._control(now)
        else:
            self.p_cmd_ag[:] = self.safe_ag
            self.p_cmd_ant[:] = self.safe_ant
            self.tau_c[:] = 0.0
            self.f_r[:] = 0.0
            self.tau[:] = 0.0
            self.tau_achieved[:] = 0.0
            self.pt[:] = self.safe_ag + self.safe_ant
            self.saturated = 0
            self.motion_check.reset()
            self._implausible = ""
            self.hold.unplace()
            if self.hold.reason in ("saturated", "no_progress"):
                self.hold.clear()
            if self.safety.reacting:
                self.safety.reset()
            if state != State.RUNNING:
                self.trajectory.hold(self.estimator.q, now)
        ph.mark(3)  # control: reference, Arimoto, C-Force, stiffness, muscle inverse
        if state != State.INIT:
            link.send_setpoints(self.p_cmd_ag.tolist(), self.p_cmd_ant.tolist())
        ph.mark(4)  # send
        self._syncing = state != State.INIT
        if self.estimator.initialised:  # before the first encoder sample q is not the arm's: no history of it
            self.q_history.write(now, self.estimator.q)
        if self.recorder is not None:
            self._record(now)
        if self.flight is not None:
            self.flight.after_cycle(now)
        if self.cycle_count % self.decimation == 0:
            self._sample(now)
        ph.mark(5)  # record: q history, recorder, flight recorder, telemetry enqueue
        ph.end()
        self.cycle_count += 1

    def _control(self, now: float) -> None:
        est = self.estimator
        q, qd = est.q, est.qd
        snap = self.perception.latest() if self.perception is not None else None
        mc = self.motion_check
        ev = self.safety.step(now, q, qd, self.p_meas_ag, self.p_meas_ant, self.trajectory, snap,
                              self.perception is not None,
                              defer=mc.enabled and mc.stalled_for(now) >= 0.5 * mc.window_s, sample_t=est.stamp)
        if ev is not None:
            self._on_contact(ev, now)
        q_ref = self.trajectory.update(now)
        if self.safety.backing_off:  # away from a standing body at the arm: the hold would keep the arm
            self.hold.unplace()     # where the field left it, millimetres from the body (docs/safety.md)
        elif self.hold.active:  # protective stop: the hold point, never the reference running on
            q_ref = self.hold.point(q)
        q_ref_free = q_ref
        leash = self.cfg.control.cforce_leash_rad
        if leash > 0.0 and self._acting:
            # the attractor the C-Force must hold against is Kp times this error: scaled to <= leash (same
            # direction) so F_R can deflect the arm instead of the moving reference dragging it through
            e = [a - b for a, b in zip(q_ref.tolist(), q.tolist(), strict=True)]
            m = max(abs(x) for x in e)
            if m > leash:
                s = leash / m
                for j, x in enumerate(e):
                    self._q_att[j] = q[j] + x * s
                q_ref = self._q_att
        self.tau_c[:] = self.controller.torque(q, qd, q_ref)
        self._snap = snap
        hist = self._snap_history
        if snap is not None and not self.vision_stale and (not hist or hist[-1] is not snap):
            while hist and snap.stamp - hist[0].stamp > APPROACH_HISTORY_S:
                hist.popleft()
            hist.append(snap)
        self.cobstacle_age = snap.age(now) if snap is not None else math.nan
        if self.vision_stale:  # the last map, grown at the assumed human speed (controller.safety.vision_fallback)
            snap = self._snap = self.fallback.snapshot(now, q)
        self.f_r[:] = self.cforce(snap, q, qd, now)
        np.add(self.tau_c, self.f_r, out=self.tau)
        if self._damp_w is not None:
            self._damp_along_repulsion(qd)
        self.pt[:] = self.active_policy.total_pressure(qd, self.f_r)
        self.safety.limit(self.tau, self.pt, self.controller.gravity)
        if self.vision_stale:
            self._blind_guard(now, q, qd)
        self._watch_progress(now, q)  # sets self._acting (F_R != 0) for this cycle
        if self.vision_stale:
            self._watch_blind(now, q)
        if self.cfg.control.hold_on_saturation:
            self._watch_hold(now, q)
        if self.motion_check.enabled:
            qs = q.tolist()
            self._implausible = self.motion_check.update(
                now, qs, [a - b for a, b in zip(q_ref_free.tolist(), qs, strict=True)], self._acting)
        # MuscleModel.command's scalar twin, straight into the working arrays (bitwise the same result)
        self.saturated = self.muscles.command_into(q, self.tau, self.pt, self.p_cmd_ag, self.p_cmd_ant,
                                                   self.tau_achieved)

    def _on_contact(self, ev: ContactEvent, now: float) -> None:
        """A contact the safety layer detected: a supervisor event and a flight-recorder dump."""
        self.supervisor.note_event(now, "contact", f"{ev.reason}; reaction {'+'.join(self.cfg.safety.reaction)}")
        if self.flight is not None:
            self.flight.recorder.trigger(f"contact: {ev.reason}", now)

    def _watch_vision(self, now: float) -> None:
        """Enter/leave the vision-stale fallback on the source's flag (sources without one never go stale)."""
        fn = getattr(self.perception, "vision_stale", None)
        stale = bool(fn(now)) if fn is not None else False
        if not stale:
            self._vision_was_up = True
        if stale == self.vision_stale:
            return
        self.vision_stale = stale
        self.vision_events.append((now, stale))
        if stale:
            self.vision_lost_count += self._vision_was_up
            last = self._snap if self._snap is not None else self.perception.latest()  # type: ignore[union-attr]
            self.fallback.enter(now, last)
            self.away.reset()
            if self.blind_contact is not None:
                self.blind_contact.reset()
            if self.retreat is not None and self.fallback.params.hold:
                pc = self.cfg.perception
                # the C-space approach measure, unless the tracker (valid static split) says that no body near
                # the arm was approaching (it fired for a standing forearm in suite seed 10028: tracked 0.003 m/s)
                seen = tracker_says_approaching(last, pc.fallback_clear_m) if pc.fallback_clear_m > 0.0 else None
                self.retreat.enter(now, list(self._snap_history), self.estimator.q,
                                   pc.fallback_retreat and seen is not False)
                if not self.retreat.active and self.retreat.clear(
                        now, remembered_bodies(last, pc.fallback_clear_m), self.estimator.q, pc.fallback_clear_m,
                        pc.fallback_bend_rad):
                    self.supervisor.note(now, "vision lost: clearing away from the bodies last seen near the arm")
                if self.retreat.active:
                    self.fallback.held = True
            if self.fallback.held:
                self.hold.engage("vision_lost", now)
                self.supervisor.note(now, "vision lost: protective stop, holding on the grown last map" + (
                    "; retreating from a body still approaching" if self.retreat is not None and self.retreat.active
                    else ""))
            else:
                self.supervisor.note(now, "vision lost: moving on at reduced speed on the grown last map")
        else:
            was_held = self.hold.reason == "vision_lost"
            if self.fallback.served:  # a grown map is no perception update the moving terms may differentiate
                self.cforce.reset()   # (costs one prepare in the loop, once; none when no map was remembered)
            self.fallback.leave()
            if self.blind_contact is not None:
                self.blind_contact.reset()
            if self.retreat is not None:
                self.retreat.leave()
            self.hold.yield_rad = self.cfg.control.hold_yield_rad
            if was_held:
                self._resume(now, "vision back: resumed")
            else:
                self.supervisor.note(now, "vision back")
        self._apply_speed_scale(now)

    def _watch_loop(self, now: float) -> None:
        """Degrade (a slower reference) while the loop overruns often; back to full speed once it keeps time."""
        if not self.degrade.update(now, self.stats.overruns):
            return
        self.supervisor.note(now, f"loop degraded: {self.degrade.overruns} overruns within "
                                  f"{self.degrade.window_s:g} s, reference speed x{self.cfg.loop.degrade_speed_scale:g}"
                             if self.degrade.degraded else "loop keeps time again: full reference speed")
        self._apply_speed_scale(now)

    def _apply_speed_scale(self, now: float) -> None:
        """The reference's speed limits: the smallest scale any degraded condition asks for."""
        scale = 1.0
        if self.vision_stale:
            scale = min(scale, self.cfg.perception.stale_speed_scale)
        if self.degrade.degraded:
            scale = min(scale, self.cfg.loop.degrade_speed_scale)
        if scale == self.speed_scale:
            return
        self.speed_scale = scale
        np.multiply(self._vmax0, self.speed_scale, out=self.trajectory.vmax)
        tr = self.trajectory
        if not tr.done(now) and not self.hold.active:  # re-plan the segment under way with the new limit
            tr.move_to(tr.target.copy(), now)

    def _resume(self, now: float, note: str) -> None:
        """End a hold: the reference re-planned from the hold point to the same target (position continuous)."""
        tr, h = self.trajectory, self.hold
        if h.active:
            target = tr.target.copy()
            tr.hold(h.q if h.placed else self.estimator.q, now)
            tr.move_to(target, now)
            h.clear()
            self.sat_watch.reset(now)
        self.supervisor.note(now, note)

    def _watch_blind(self, now: float, q: FloatArray) -> None:
        """Vision lost: motion only away from the remembered bodies (controller.safety.vision_fallback.AwayGate)."""
        fb, h = self.fallback, self.hold
        if not fb.params.hold or fb.released or h.reason in ("saturated", "no_progress"):
            return
        held = h.reason == "vision_lost"
        start = h.q if held and h.placed else q
        d = [a - b for a, b in zip(self.trajectory.target.tolist(), start.tolist(), strict=True)]
        if held:
            if self.cfg.perception.fallback_motion == "stop" or (self.retreat is not None and self.retreat.active) \
                    or (self.blind_contact is not None and self.blind_contact.recent):
                return  # a protective stop for as long as vision is lost / retreating / after a blind contact
            if max(abs(x) for x in d) > self.cfg.control.target_tolerance_rad and \
                    self.away.may_move(now, self.f_r, d):
                fb.held = False
                self._resume(now, "vision lost: moving on, away from the remembered bodies")
        elif self.away.must_hold(self.f_r, d):
            fb.held = True
            self.away.reset()
            h.engage("vision_lost", now)
            self.supervisor.note(now, "vision lost: protective stop, the task leads towards remembered bodies")

    def _blind_guard(self, now: float, q: FloatArray, qd: FloatArray) -> None:
        """Vision lost (controller.safety.blind_guard): a detected contact floats the arm (tau = G - Kd qd) at the
        softest P_t that holds it, the hold point following the arm, and when it ends the hold point retracts
        along the push (bounded); a body still approaching at the loss moves the hold point away from it."""
        bc, h, rt = self.blind_contact, self.hold, self.retreat
        if bc is not None and not self.fallback.released:
            obs = self.safety.observer
            was = bc.floating
            if bc.update(now, q, qd, self.p_meas_ag, self.p_meas_ant, None if obs is None else self.safety.residual):
                if rt is not None:
                    rt.leave()  # a contact ends any retreat: the body is here, not where the map said
                if h.reason != "vision_lost":
                    h.engage("vision_lost", now)
                    self.fallback.held = True
                h.unplace()  # the hold point is wherever the body pushes the arm
                g = self.controller.gravity
                # a damped float: it yields to the body, and the damping keeps a light arm from bouncing off
                # its joint stop (or swinging) back into it (a plain tau = G did: suite seed 10005, 237 N)
                np.subtract(g, self._kd * qd, out=self.tau)
                np.minimum(self.pt, holding_pt(self.muscles, q, g, self.cfg.pressure.pt_max_bar), out=self.pt)
                return
            if bc.recent:  # after a blind contact the remembered map is proven wrong here (blind_guard docstring)
                self.tau -= self.f_r
                self.f_r[:] = 0.0
            if was and rt is not None and bc.push_nm is not None and \
                    rt.retract(now, bc.push_nm, self.cfg.perception.fallback_retract_m):
                self.supervisor.note(now, "vision lost: blind contact over, retracting along the push, then holding")
        if rt is not None and rt.active and h.reason == "vision_lost" and h.placed:
            h.q += rt.step(now, h.q, self._blocked, q)
        # a retract's hold point leads the arm (blind_guard.RETRACT_LEAD_RAD); otherwise the usual yield band
        h.yield_rad = RETRACT_LEAD_RAD if rt is not None and rt.leading else self.cfg.control.hold_yield_rad

    def _blocked(self, q: FloatArray) -> bool:
        """Is q in an occupied cell of the map served now (the grown remembered one while vision is lost)?"""
        return self._snap is not None and occupied_at(self._snap, q)

    def _watch_hold(self, now: float, q: FloatArray) -> None:
        """No creeping into a held-off body: a saturated F_R (or no progress while it acts) holds the reference;
        it resumes once F_R has eased (controller.safety.reference_hold)."""
        h, w = self.hold, self.sat_watch
        fr = self.f_r.tolist()
        if h.reason == "vision_lost":
            return
        if h.active:
            if w.may_resume(now, fr):
                self._resume(now, f"held off by a body ({h.reason}): resumed")
            return
        err = max(abs(a - b) for a, b in zip(q.tolist(), self.trajectory.target.tolist(), strict=True))
        why = w.engage_reason(now, fr, err)
        if why and err > self.cfg.control.target_tolerance_rad:
            h.engage(why, now)
            self.supervisor.note(now, f"held off by a body ({why}): reference holds")

    def _damp_along_repulsion(self, qd: FloatArray) -> None:
        """Adds d = -beta W^1/2 n n^T W^1/2 qd to tau while F_R acts (n = F_R/|F_R|, W = Kd): dissipation
        along the repulsion only, so the arm does not bounce off the steep field and back in
        (control.cforce_damping). d is scaled down (direction kept, so still dissipative) until every joint's
        F_R + d stays within cforce.max_force_nm and keeps F_R's sign: it brakes, it never pulls inwards."""
        fr = self.f_r.tolist()
        norm = math.sqrt(sum(x * x for x in fr))
        if norm == 0.0:
            return
        w, lim, beta = self._damp_w, self._force_lim, self._damp_beta
        assert w is not None
        a = sum(wj * (x / norm) * v for wj, x, v in zip(w, fr, qd.tolist(), strict=True))
        d = [-beta * wj * (x / norm) * a for wj, x in zip(w, fr, strict=True)]
        alpha = 1.0
        for x, dj, lj in zip(fr, d, lim, strict=True):
            if dj == 0.0:
                continue
            bound = (lj if x > 0.0 else 0.0) if dj > 0.0 else (-lj if x < 0.0 else 0.0)
            alpha = min(alpha, max(0.0, (bound - x) / dj))
        for j, dj in enumerate(d):
            self.tau[j] += alpha * dj

    def _watch_progress(self, now: float, q: FloatArray) -> None:
        """Stall = no progress (``control.stall_progress_rad``) toward the target for ``stall_timeout_s``
        while a C-Force acts; the timer restarts whenever F_R is zero or progress is made."""
        acting = self._acting = any(self.f_r.tolist())
        if not acting:  # free motion (the common case): restart the watch, nothing else to compute
            self._best_err, self._progress_t = math.inf, now
            if self.stalled:
                self.stalled, self.stall_since = "", math.nan
            return
        c = self.cfg.control
        qs = q.tolist()
        err = max(abs(a - b) for a, b in zip(qs, self.trajectory.target.tolist(), strict=True))
        if err <= c.target_tolerance_rad or err < self._best_err - c.stall_progress_rad:
            self._best_err = err
            self._progress_t = now
            if self.stalled:
                self.stalled, self.stall_since = "", math.nan
        elif not self.stalled and now - self._progress_t >= c.stall_timeout_s:
            at_limit = any(abs(x) >= lim for x, lim in zip(qs, self._near_limit, strict=True))
            self.stalled = "boundary" if at_limit else "balance"
            self.stall_since = self._progress_t

    def _values(self) -> dict[str, FloatArray]:
        return {"q": self.estimator.q, "qd": self.estimator.qd, "q_ref": self.trajectory.q_ref,
                "q_target": self.trajectory.target, "tau_c": self.tau_c, "f_r": self.f_r, "tau": self.tau,
                "tau_achieved": self.tau_achieved, "p_cmd_ag": self.p_cmd_ag, "p_cmd_ant": self.p_cmd_ant,
                "p_meas_ag": self.p_meas_ag, "p_meas_ant": self.p_meas_ant, "pt": self.pt}

    def _record(self, now: float) -> None:
        assert self.recorder is not None
        self.recorder.record(now, STATE_CODES[self.supervisor.state], {**self._values(),
                                                                       "residual": self.safety.residual})

    def _sample(self, now: float) -> None:
        st = self.stats
        i = (st.cycles - 1) % st.capacity if st.cycles else 0
        self.seq += 1
        v: dict[str, Any] = {k: a.copy() for k, a in self._values().items()}
        snap = self._snap if self.supervisor.state == State.RUNNING else (
            self.perception.latest() if self.perception is not None else None)
        vis: dict[str, Any] = {}
        if snap is not None:
            ss = snap.stats
            vis = {"min_distance_m": math.nan if snap.min_distance_m is None else float(snap.min_distance_m),
                   "occupied_cells": int(ss.get("occupied_cells", -1)),  # -1: not reported (null)
                   "occluded_cells": int(ss.get("occluded_cells", -1)),
                   "perception_update_ms": float(ss.get("update_ms", math.nan)),
                   "perception_e2e_ms": float(ss.get("e2e_ms", math.nan)),
                   "camera_pose_residual": float(ss.get("pose_residual", math.nan)), **body_fields(snap)}
            if self.supervisor.state != State.RUNNING:
                self.cobstacle_age = snap.age(now)
        self.telemetry.put(StateSample(
            seq=self.seq, t=now, cycle=self.cycle_count, state=self.supervisor.state.value,
            reason=self.supervisor.reason, **v,
            stiffness_pct=self.pt * (100.0 / self.cfg.pressure.pt_max_bar), saturated=self.saturated,
            policy=str(self.active_policy.name), cforce=str(self.cforce.name), cobstacle_age_s=self.cobstacle_age,
            lateness_us=float(st.lateness[i]) * 1e6, compute_us=float(st.compute[i]) * 1e6, overruns=st.overruns,
            vision_stale=self.vision_stale, speed_scale=self.speed_scale, stall=self.stalled,
            fallback=self.fallback.mode, hold=self.hold.reason, fallback_growth_m=self.fallback.growth_m, **vis,
            **self.safety.telemetry()))

    @property
    def active_policy(self) -> StiffnessPolicy:
        """The policy P_t comes from now: the configured one, or V-VST while vision is stale."""
        if self.vision_stale:
            mode = self.cfg.perception.stale_stiffness
            if not self.fallback.released or mode == "low":
                return self._blind_policy  # never V-VST's maximum against a pinned person
            if mode == "v_vst":
                return self._fallback
        return self.stiffness

    def joint_state(self) -> FloatArray:
        """A copy of the estimated q (e.g. the ``q_source`` of a perception worker's self-filter)."""
        return self.estimator.q.copy()

    def joint_state_at(self, t: float) -> FloatArray | None:
        """The estimated q of the newest cycle at or before ``t`` (loop clock), from ~1 s of history; the
        oldest entry when ``t`` is older, the current q when there is no history yet; None before the first
        encoder sample (no arm state: perception then does not map the frame). Any thread."""
        q = self.q_history.at(t)
        if q is not None:
            return q
        return self.joint_state() if self.estimator.initialised else None

    # ------------------------------------------------------------------ status (any thread)
    def vision_status(self) -> dict[str, Any]:
        src = self.perception
        fb = self.fallback
        out: dict[str, Any] = {"attached": src is not None, "stale": self.vision_stale,
                               "lost_count": self.vision_lost_count,
                               "speed_scale": self.speed_scale, "fallback": fb.mode or None,
                               "fallback_growth_m": None if math.isnan(fb.growth_m) else round(fb.growth_m, 4),
                               "fallback_since": None if math.isnan(fb.since) else round(fb.since, 4),
                               "fallback_floating": self.blind_contact is not None and self.blind_contact.floating,
                               "fallback_contacts": 0 if self.blind_contact is None else self.blind_contact.contacts,
                               "fallback_retreating": bool(self.retreat is not None and self.retreat.active),
                               # remembered maps grown on the loop thread / ahead on the grower's (fallback_grower)
                               "fallback_maps_grown_in_loop": fb.grown_here,
                               "fallback_maps_grown_ahead": 0 if fb.grower is None else fb.grower.built,
                               "events": [{"t": round(t, 4), "stale": s} for t, s in list(self.vision_events)]}
        stats = getattr(src, "stats", None)
        if callable(stats):
            out["perception"] = {k: (round(v, 4) if math.isfinite(v) else None) for k, v in stats().items()}
        scene = getattr(src, "scene_status", None)  # static scene / bodies reasons (docs/perception.md)
        if callable(scene):
            out["scene"] = scene()
        return out

    def status(self, loop_summary: dict[str, Any] | None = None) -> dict[str, Any]:
        """``loop_summary``: a recent ``stats.summary()`` to reuse (its percentiles over the whole ring are most
        of a status build's cost; the command gateway's status record passes one at most 1 s old)."""
        link = self.link
        return {
            "v": 1,
            "state": self.supervisor.state.value,
            "reason": self.supervisor.reason,
            "transitions": [{"t": round(t, 4), "state": s.value, "reason": r}
                            for t, s, r in list(self.supervisor.transitions)[-10:]],
            "boards": {self._names.get(n, str(n)): {
                "state": board_state_name(b.state),
                "alive": b.alive, "error_code": b.error_code} for n, b in link.boards.items()},
            "bus_counters": dict(link.counters),
            "plausibility": {"faults": dict(self.bus_check.faults),
                             "peak_speed_radps": [round(v, 3) for v in self.bus_check.peak_speed_radps]},
            "q": [round(float(x), 5) for x in self.estimator.q],
            "q_target": [round(float(x), 5) for x in self.trajectory.target],
            "policy": str(self.stiffness.name), "cforce": str(self.cforce.name),
            "vision": self.vision_status(),
            "hold": {"reason": self.hold.reason or None,
                     "since": None if math.isnan(self.hold.since) else round(self.hold.since, 4)},
            "safety": self.safety.status(),
            "events": [{"t": round(t, 4), "kind": k, "reason": r} for t, k, r in self.supervisor.events[-10:]],
            "stall": {"kind": self.stalled or None,
                      "since": None if math.isnan(self.stall_since) else round(self.stall_since, 4),
                      "timeout_s": self.cfg.control.stall_timeout_s},
            "rate_hz": self.rate_hz,
            "telemetry": {"queued": self.telemetry.put_count, "dropped": self.telemetry.dropped},
            "loop": {**(self.stats.summary() if loop_summary is None else loop_summary),
                     "degraded": self.degrade.degraded,
                     "degrade_episodes": self.degrade.episodes,
                     # with a reused summary (the gateway's status record), histograms of the last second too
                     "phase_histograms": self.phases.histograms(1.0 if loop_summary is not None else 0.0)},
        }
