"""The service's lifecycle and safety state machine (ros2_control hardware lifecycle in spirit).

    init → waiting_for_boards → ready → running
                 ▲                ▲ │      │ stop
                 │ reset          │ │      ▼
               fault ◄────────────┴─┴── safe_stop   (reset from safe_stop → ready)

Checked every cycle, in this order, while ready or running: a board in FAULT (heartbeat/EMCY), a lost
heartbeat, implausible feedback (an encoder step faster than the joint can move, a pressure outside the
sensor's range, a sensor-fault bit), stale encoder feedback, stale pressure feedback, a joint beyond its
limit (+ margin, running only), ``overrun_fault_count`` consecutive overruns. The first that fires latches
``fault`` with its reason in the *same* cycle, and the service then sends the safe pressures every cycle;
nothing but an explicit ``reset`` leaves ``fault``. The bounds in cycles are in docs/supervisor.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class State(StrEnum):
    INIT = "init"
    WAITING_FOR_BOARDS = "waiting_for_boards"
    READY = "ready"
    RUNNING = "running"
    SAFE_STOP = "safe_stop"
    FAULT = "fault"


@dataclass
class Health:
    """What the loop knows about its hardware this cycle (refilled in place every cycle)."""

    boards_seen: bool = False          # a heartbeat from every board
    boards_operational: bool = False   # every board reports OPERATIONAL
    faulted_board: str = ""            # name of a board reporting FAULT ('' if none)
    heartbeat_lost: str = ""           # name of a board whose heartbeat timed out ('' if none)
    encoder_age_s: float = math.inf
    pressure_age_s: float = math.inf   # the oldest of the valve boards' pressure feedback
    q: FloatArray = field(default_factory=lambda: np.zeros(3))
    consecutive_overruns: int = 0
    implausible: str = ""              # controller.safety.plausibility: a driven joint that does not move
    bus_implausible: str = ""          # controller.safety.bus_plausibility: encoder step, pressure range, fault bit


@dataclass(frozen=True)
class SupervisorLimits:
    feedback_timeout_s: float
    joint_limits: FloatArray
    limit_margin_rad: float = 0.05
    overrun_fault_count: int = 50


class Supervisor:
    def __init__(self, limits: SupervisorLimits) -> None:
        self.limits = limits
        self._bounds = (np.asarray(limits.joint_limits, dtype=float) + limits.limit_margin_rad).tolist()
        self.state = State.INIT
        self.reason = ""
        self.since = 0.0
        self.transitions: list[tuple[float, State, str]] = []  # bounded: trimmed to the last 64
        self._pending_start = False
        self.events: list[tuple[float, str, str]] = []  # (t, kind, reason): e.g. contacts; bounded to 64

    def note_event(self, now: float, kind: str, reason: str) -> None:
        """Record a safety event that does not change the state (a contact the arm reacted to)."""
        self.events.append((now, kind, reason))
        if len(self.events) > 64:
            del self.events[0]

    # -- requests from commands (called by the loop thread when it drains the command queue) --
    def request_start(self) -> tuple[bool, str]:
        if self.state in (State.READY, State.RUNNING):
            self._pending_start = True
            return True, ""
        return False, f"state is {self.state.value}: a move needs ready or running" + (
            " (send reset first)" if self.state in (State.FAULT, State.SAFE_STOP) else "")

    def request_stop(self, now: float) -> tuple[bool, str]:
        if self.state in (State.FAULT, State.SAFE_STOP):
            return True, ""
        self._enter(State.SAFE_STOP, now, "stop command")
        return True, ""

    def request_reset(self, now: float) -> tuple[bool, str]:
        if self.state == State.FAULT:
            self._enter(State.WAITING_FOR_BOARDS, now, "reset after fault: " + self.reason)
            return True, ""
        if self.state == State.SAFE_STOP:
            self._enter(State.READY, now, "reset after stop")
            return True, ""
        return False, f"state is {self.state.value}: nothing to reset"

    # -- the per-cycle step --
    def _enter(self, state: State, now: float, reason: str) -> None:
        self.state, self.reason, self.since = state, reason, now
        self.transitions.append((now, state, reason))
        if len(self.transitions) > 64:
            del self.transitions[0]
        if state not in (State.READY, State.RUNNING):
            self._pending_start = False

    def note(self, now: float, reason: str) -> None:
        """A degraded mode inside the current state (e.g. running on a protective stop after vision loss):
        the reason changes and the change is logged in ``transitions``; the state does not. In ``fault`` and
        ``safe_stop`` the latched reason stays what it is (it says why the arm stopped); the note is logged."""
        if self.state not in (State.FAULT, State.SAFE_STOP):
            self.reason = reason
        self.transitions.append((now, self.state, reason))
        if len(self.transitions) > 64:
            del self.transitions[0]

    def check(self, h: Health) -> str:
        """The first failed safety check ('' if all pass)."""
        lim = self.limits
        if h.faulted_board:
            return f"board {h.faulted_board} reports FAULT"
        if h.heartbeat_lost:
            return f"heartbeat lost: {h.heartbeat_lost}"
        if h.bus_implausible:
            return h.bus_implausible
        if not h.encoder_age_s <= lim.feedback_timeout_s:
            return f"encoder feedback stale ({h.encoder_age_s * 1e3:.1f} ms)"
        if not h.pressure_age_s <= lim.feedback_timeout_s:
            return f"pressure feedback stale ({h.pressure_age_s * 1e3:.1f} ms)"
        if self.state == State.RUNNING:
            if h.implausible:
                return h.implausible
            for j, (x, bound) in enumerate(zip(h.q.tolist(), self._bounds, strict=False)):
                if abs(x) > bound:
                    return f"joint {j + 1} at {x:+.3f} rad beyond limit ±{lim.joint_limits[j]:.3f}"
        if h.consecutive_overruns >= lim.overrun_fault_count:
            return f"{h.consecutive_overruns} consecutive loop overruns"
        return ""

    def step(self, h: Health, now: float) -> State:
        s = self.state
        if s == State.INIT:
            self._enter(State.WAITING_FOR_BOARDS, now, "start-up")
        elif s == State.WAITING_FOR_BOARDS:
            if h.boards_operational and not self.check(h):
                self._enter(State.READY, now, "all boards operational, feedback fresh")
        elif s in (State.READY, State.RUNNING):
            why = self.check(h)
            if not why and not h.boards_operational:
                why = "a board left OPERATIONAL"
            if why:
                self._enter(State.FAULT, now, why)
            elif s == State.READY and self._pending_start:
                self._enter(State.RUNNING, now, "move command")
        self._pending_start = False
        return self.state

    @property
    def commanding(self) -> bool:
        """True when the controller's setpoints go to the valves; otherwise the safe pressures do."""
        return self.state == State.RUNNING
