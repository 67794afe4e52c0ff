"""Telemetry: the versioned payload schema, a bounded drop-oldest queue and the publisher thread.

The loop only ever appends a small sample to a ``deque`` (never blocks, never waits on Zenoh); when the
queue is full the oldest sample is dropped and counted. A daemon thread drains the queue, encodes JSON and
publishes with express + drop congestion control, so a slow subscriber costs telemetry, not control.
Payloads are documented in docs/telemetry.md (schema version :data:`SCHEMA_VERSION`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
T = TypeVar("T")
FloatArray = NDArray[np.float64]


class DropOldestQueue(Generic[T]):
    """A bounded single-producer queue: ``put`` never blocks; a full queue loses its oldest item."""

    def __init__(self, maxlen: int) -> None:
        self.maxlen = maxlen
        self._dq: deque[T] = deque(maxlen=maxlen)
        self._event = threading.Event()
        self.dropped = 0
        self.put_count = 0

    def put(self, item: T) -> bool:
        """Append ``item``; False when an older item had to be dropped to make room."""
        full = len(self._dq) >= self.maxlen
        if full:
            self.dropped += 1
        self._dq.append(item)  # deque(maxlen) discards the left end atomically
        self.put_count += 1
        self._event.set()
        return not full

    def pop(self) -> T | None:
        try:
            return self._dq.popleft()
        except IndexError:
            return None

    def drain(self) -> list[T]:
        out: list[T] = []
        while True:
            item = self.pop()
            if item is None:
                return out
            out.append(item)

    def wait(self, timeout: float) -> bool:
        got = self._event.wait(timeout)
        self._event.clear()
        return got

    def wake(self) -> None:
        """Wake a consumer waiting on this queue (another producer has work for it)."""
        self._event.set()

    def __len__(self) -> int:
        return len(self._dq)


@dataclass(slots=True)
class StateSample:
    """One decimated cycle, copied out of the loop's working arrays (encoded later, off the loop)."""

    seq: int
    t: float
    cycle: int
    state: str
    reason: str
    q: FloatArray
    qd: FloatArray
    q_ref: FloatArray
    q_target: FloatArray
    tau_c: FloatArray
    f_r: FloatArray
    tau: FloatArray
    tau_achieved: FloatArray
    p_cmd_ag: FloatArray
    p_cmd_ant: FloatArray
    p_meas_ag: FloatArray
    p_meas_ant: FloatArray
    pt: FloatArray
    stiffness_pct: FloatArray
    saturated: int          # bit j set = joint j's torque yielded to P_t
    policy: str
    cforce: str
    cobstacle_age_s: float  # NaN when no perception snapshot is attached
    lateness_us: float
    compute_us: float
    overruns: int
    # perception and progress (added in schema 1: older producers leave the defaults)
    vision_stale: bool = False
    speed_scale: float = 1.0
    stall: str = ""                  # "", "balance" or "boundary"
    min_distance_m: float = math.nan
    occupied_cells: int = -1         # -1: no snapshot / not reported
    occluded_cells: int = -1
    perception_update_ms: float = math.nan
    perception_e2e_ms: float = math.nan
    # bodies (issue 12; docs/perception.md "Bodies"): NaN / -1 = unknown (null)
    separation_m: float = math.nan
    approach_mps: float = math.nan
    nearest_link: int = -1
    bodies: int = -1
    static_distance_m: float = math.nan
    dynamic_distance_m: float = math.nan
    scene: str = ""                  # static-scene reasons, comma-separated ("" ok / no perception)
    camera_pose_residual: float = math.nan  # self-filter residual (pose_monitor): ~0 while the camera is in place
    # safety layer (controller/safety/layer.py): reaction stage, contact residual, SSM
    reaction: str = ""               # "", "retract", "hold" or "float"
    contact: bool = False            # the contact detector is active
    residual_nm: FloatArray | None = None
    contact_threshold_nm: FloatArray | None = None  # this sample's detection thresholds (dynamic; None: off)
    ssm: str = "off"                 # off, clear, limited, stop, unknown, reacting
    safety_speed_scale: float = 1.0
    ssm_distance_m: float = math.nan  # the separation SSM used (the body's, or the nearest seen point)
    protective_distance_m: float = math.nan

    # vision-lost fallback and reference hold (issue 20; older producers leave the defaults)
    fallback: str = ""               # "", "hold" (protective stop) or "released" (operator release, still blind)
    hold: str = ""                   # "", "vision_lost", "saturated" or "no_progress"
    fallback_growth_m: float = math.nan  # Cartesian growth of the remembered map now (NaN: not in fallback)


def body_fields(snap: Any) -> dict[str, Any]:
    """The snapshot's body fields as StateSample keyword arguments (None -> NaN / -1: unknown)."""
    def fl(x: float | None) -> float:
        return math.nan if x is None else float(x)

    nl = getattr(snap, "nearest_link", None)
    sep = getattr(snap, "separation_m", None)
    return {"separation_m": fl(sep), "approach_mps": fl(getattr(snap, "approach_mps", None)),
            "nearest_link": -1 if nl is None else int(nl),
            # the count is known only when the tracker ran, i.e. separation is known (inf: no body in view)
            "bodies": -1 if sep is None else int(getattr(snap, "bodies", 0)),
            "static_distance_m": fl(getattr(snap, "static_distance_m", None)),
            "dynamic_distance_m": fl(getattr(snap, "dynamic_distance_m", None)),
            "scene": ",".join(getattr(snap, "scene_status", ()))}


def _r(a: FloatArray, nd: int = 5) -> list[float | None]:
    """Rounded floats; NaN/inf (e.g. no pressure reading yet) become null so the payload is strict JSON."""
    return [round(float(x), nd) if math.isfinite(x) else None for x in a]


def _f(x: float, nd: int) -> float | None:
    return round(x, nd) if math.isfinite(x) else None


def encode_state(s: StateSample) -> bytes:
    doc: dict[str, Any] = {
        "v": SCHEMA_VERSION, "seq": s.seq, "t": round(s.t, 6), "cycle": s.cycle,
        "state": s.state, "reason": s.reason,
        "q": _r(s.q), "qd": _r(s.qd), "q_ref": _r(s.q_ref), "q_target": _r(s.q_target),
        "tau_c": _r(s.tau_c, 4), "f_r": _r(s.f_r, 4), "tau": _r(s.tau, 4), "tau_achieved": _r(s.tau_achieved, 4),
        "p_cmd_ag": _r(s.p_cmd_ag, 4), "p_cmd_ant": _r(s.p_cmd_ant, 4),
        "p_meas_ag": _r(s.p_meas_ag, 4), "p_meas_ant": _r(s.p_meas_ant, 4),
        "pt": _r(s.pt, 4), "stiffness_pct": _r(s.stiffness_pct, 2), "saturated": s.saturated,
        "policy": s.policy, "cforce": s.cforce,
        "cobstacle_age_s": round(s.cobstacle_age_s, 4) if math.isfinite(s.cobstacle_age_s) else None,
        "lateness_us": round(s.lateness_us, 1), "compute_us": round(s.compute_us, 1), "overruns": s.overruns,
        "vision_stale": s.vision_stale, "speed_scale": round(s.speed_scale, 3), "stall": s.stall or None,
        "min_distance_m": _f(s.min_distance_m, 4),
        "occupied_cells": s.occupied_cells if s.occupied_cells >= 0 else None,
        "occluded_cells": s.occluded_cells if s.occluded_cells >= 0 else None,
        "perception_update_ms": _f(s.perception_update_ms, 3), "perception_e2e_ms": _f(s.perception_e2e_ms, 3),
        "separation_m": _f(s.separation_m, 4), "approach_mps": _f(s.approach_mps, 3),
        "nearest_link": s.nearest_link if s.nearest_link >= 0 else None,
        "bodies": s.bodies if s.bodies >= 0 else None,
        "static_distance_m": _f(s.static_distance_m, 4), "dynamic_distance_m": _f(s.dynamic_distance_m, 4),
        "scene": s.scene or None,
        "camera_pose_residual": _f(s.camera_pose_residual, 4),
        "fallback": s.fallback or None, "hold": s.hold or None, "fallback_growth_m": _f(s.fallback_growth_m, 4),
        "reaction": s.reaction or None, "contact": s.contact,
        "residual_nm": None if s.residual_nm is None else _r(s.residual_nm, 3),
        "contact_threshold_nm": None if s.contact_threshold_nm is None else _r(s.contact_threshold_nm, 3),
        "ssm": s.ssm,
        "safety_speed_scale": round(s.safety_speed_scale, 3), "ssm_distance_m": _f(s.ssm_distance_m, 4),
        "protective_distance_m": _f(s.protective_distance_m, 4),
    }
    return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()


def encode_loop(seq: int, t: float, summary: dict[str, Any], extra: dict[str, Any]) -> bytes:
    doc = {"v": SCHEMA_VERSION, "seq": seq, "t": round(t, 6), **summary, **extra}
    return json.dumps(doc, separators=(",", ":")).encode()


def decode(payload: bytes | str) -> dict[str, Any]:
    """Parse a telemetry payload; raises ValueError on a schema version this code does not know."""
    doc = json.loads(payload)
    if not isinstance(doc, dict) or doc.get("v") != SCHEMA_VERSION:
        raise ValueError(f"unknown telemetry schema version {doc.get('v') if isinstance(doc, dict) else None!r}")
    return doc


def keys(robot: str) -> dict[str, str]:
    root = f"softarm/{robot}"
    return {"state": f"{root}/telemetry/state", "loop": f"{root}/telemetry/loop", "status": f"{root}/status",
            "alive": f"{root}/alive", "cmd": f"{root}/cmd", "reply": f"{root}/cmd/reply"}


class TelemetryPublisher:
    """Daemon thread: drains the state queue onto ``telemetry/state`` and publishes ``telemetry/loop``.

    ``loop_info()`` is called at ``loop_period_s`` from this thread (percentiles are computed here, never
    in the loop). ``replies`` carries command replies; it is drained first and never decimated.
    """

    def __init__(self, session: Any, robot: str, queue: DropOldestQueue[StateSample],
                 loop_info: Callable[[], dict[str, Any]], loop_period_s: float = 1.0,
                 replies: DropOldestQueue[bytes] | None = None, rt_priority: int = 0) -> None:
        import zenoh

        self.rt_priority = rt_priority
        self.keys = keys(robot)
        self.queue = queue
        self.replies = replies
        self.loop_info = loop_info
        self.loop_period_s = loop_period_s
        opts: dict[str, Any] = {"encoding": zenoh.Encoding.APPLICATION_JSON,
                                "congestion_control": zenoh.CongestionControl.DROP, "express": True}
        self._pub_state = session.declare_publisher(self.keys["state"], **opts)
        self._pub_loop = session.declare_publisher(self.keys["loop"], **opts)
        self._pub_reply = session.declare_publisher(
            self.keys["reply"], encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK)
        self.published = 0
        self.errors = 0
        self._loop_seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="softarm-telemetry", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.queue.wake()
        self._thread.join(timeout=2.0)
        for p in (self._pub_state, self._pub_loop, self._pub_reply):
            with contextlib.suppress(Exception):  # the session may already be closed
                p.undeclare()

    def publish_loop_now(self, t: float) -> None:
        self._loop_seq += 1
        self._pub_loop.put(encode_loop(self._loop_seq, t, self.loop_info(), {}))

    def _run(self) -> None:
        import time

        if self.rt_priority > 0:
            # A GIL holder preempted by an ordinary process stalls the loop thread for a whole timeslice;
            # on SCHED_FIFO (below the loop) this thread's short GIL bursts cannot be preempted that way.
            from controller.service.rt import set_fifo

            ok, why = set_fifo(self.rt_priority)
            if not ok:
                log.warning("telemetry thread: %s", why)

        next_loop = time.monotonic() + self.loop_period_s
        while not self._stop.is_set():
            self.queue.wait(0.05)
            try:
                if self.replies is not None:
                    for r in self.replies.drain():
                        self._pub_reply.put(r)
                for s in self.queue.drain():
                    self._pub_state.put(encode_state(s))
                    self.published += 1
                now = time.monotonic()
                if now >= next_loop:
                    next_loop = now + self.loop_period_s
                    self.publish_loop_now(now)
            except Exception as exc:  # noqa: BLE001 - telemetry must never take the service down
                self.errors += 1
                if self.errors < 5:
                    log.warning("telemetry publish failed: %s", exc)
