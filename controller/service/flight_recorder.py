"""Flight recorder: the last seconds of full-rate state, written to disk when something goes wrong.

The loop calls :meth:`FlightRecorder.record` every cycle: a handful of stores into preallocated numpy rows,
no allocation, no lock, no I/O. :meth:`FlightRecorder.trigger` (a fault, from the loop or any thread) only
notes the sample index; recording goes on for ``post_s`` seconds, then a background thread copies the
window ``[trigger - pre, trigger + post)`` out of the ring and writes ``<name>.npz`` plus a ``<name>.json``
sidecar, each to a temporary name first and then renamed, so a reader never sees half a file (the JSON
is renamed last: its presence means the dump is complete). The ring holds the window plus a slack of
:data:`SLACK_S` seconds, so the writer cannot lap the window while the thread copies it; if it ever did
(the thread starved for that long) the sidecar says so (``"torn": true``) instead of lying.

Arrays in the npz: ``index`` (int64, the cycle's sample number: continuous unless torn), ``t`` (s, the
loop's clock), ``state`` (int8, code of :data:`STATE_NAMES` in the sidecar), ``q``, ``qd``, ``q_ref``
(rad, rad/s), ``tau``, ``f_r`` (N m), ``p_cmd``, ``p_meas`` (bar, shape (N, 2, n): [agonist, antagonist]),
``pt`` (bar).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.service.supervisor import State

log = logging.getLogger(__name__)

SLACK_S = 2.0
VECTOR_FIELDS = ("q", "qd", "q_ref", "tau", "f_r", "pt")
PAIR_FIELDS = ("p_cmd", "p_meas")
FORMAT_VERSION = 1
NEVER = 1 << 62


@dataclass
class _Event:
    reason: str
    index: int          # first sample recorded after the trigger
    t: float            # loop clock at the trigger
    wall: float         # time.time() at the trigger
    end: int            # dump when this many samples have been recorded
    also: list[str] = field(default_factory=list)


class FlightRecorder:
    def __init__(self, out_dir: str | Path, rate_hz: float, n_joints: int = 3, *, pre_s: float = 5.0,
                 post_s: float = 2.0, max_dumps: int = 50, state_names: Sequence[str] = ()) -> None:
        self.out_dir = Path(out_dir)
        self.rate_hz = float(rate_hz)
        self.pre = int(round(pre_s * rate_hz))
        self.post = int(round(post_s * rate_hz))
        self.capacity = self.pre + self.post + int(math.ceil(SLACK_S * rate_hz)) + 1
        self.max_dumps = max_dumps
        self.state_names = list(state_names)
        cap, n = self.capacity, n_joints
        self.index = np.zeros(cap, dtype=np.int64)
        self.t = np.zeros(cap)
        self.state = np.zeros(cap, dtype=np.int8)
        self.vec = {f: np.zeros((cap, n)) for f in VECTOR_FIELDS}
        self.pair = {f: np.zeros((cap, 2, n)) for f in PAIR_FIELDS}
        self._q, self._qd, self._q_ref = self.vec["q"], self.vec["qd"], self.vec["q_ref"]
        self._tau, self._f_r, self._pt = self.vec["tau"], self.vec["f_r"], self.vec["pt"]
        self._p_cmd, self._p_meas = self.pair["p_cmd"], self.pair["p_meas"]
        self.count = 0
        """Samples recorded so far (the next sample's index)."""
        self.dumps: list[Path] = []
        """Finished dumps (npz paths), oldest first."""
        self.triggers = 0
        self.errors = 0
        self._pending: list[_Event] = []
        self._next_end = NEVER          # record() wakes the thread at this count (a hint: it also polls)
        self._writing = 0
        self._lock = threading.Lock()   # trigger() vs the dump thread; never taken by record()
        self._wake = threading.Event()
        self._stop = False
        self._thread: threading.Thread | None = None

    @classmethod
    def from_config(cls, cfg: Any, rate_hz: float, n_joints: int = 3,
                    state_names: Sequence[str] = ()) -> FlightRecorder:
        """From a :class:`controller.config.recorder.FlightRecorderConfig`."""
        return cls(cfg.dir, rate_hz, n_joints, pre_s=cfg.pre_s, post_s=cfg.post_s, max_dumps=cfg.max_dumps,
                   state_names=state_names)

    # ------------------------------------------------------------------ the loop's side
    def record(self, t: float, state: int, q: ArrayLike, qd: ArrayLike, q_ref: ArrayLike, tau: ArrayLike,
               f_r: ArrayLike, p_cmd_ag: ArrayLike, p_cmd_ant: ArrayLike, p_meas_ag: ArrayLike,
               p_meas_ant: ArrayLike, pt: ArrayLike) -> None:
        """One cycle's state; copies into the ring (the caller may reuse its arrays)."""
        k = self.count
        i = k % self.capacity
        self.index[i] = k
        self.t[i] = t
        self.state[i] = state
        self._q[i] = q
        self._qd[i] = qd
        self._q_ref[i] = q_ref
        self._tau[i] = tau
        self._f_r[i] = f_r
        pc, pm = self._p_cmd[i], self._p_meas[i]
        pc[0] = p_cmd_ag
        pc[1] = p_cmd_ant
        pm[0] = p_meas_ag
        pm[1] = p_meas_ant
        self._pt[i] = pt
        self.count = k + 1
        if k + 1 >= self._next_end:
            self._next_end = NEVER
            self._wake.set()

    def trigger(self, reason: str, now: float) -> bool:
        """Mark a fault at loop time ``now``; True when it opens a new dump, False when it joins the open one.

        Never blocks on I/O: the dump is written by the background thread once ``post_s`` has been recorded.
        """
        self.triggers += 1
        with self._lock:
            if self._pending and self.count < self._pending[-1].end:
                self._pending[-1].also.append(reason)
                return False
            k = self.count
            self._pending.append(_Event(reason, k, float(now), time.time(), k + self.post))
            self._next_end = min(self._next_end, k + self.post)
        self._ensure_thread()
        if self.post == 0:
            self._wake.set()
        return True

    # ------------------------------------------------------------------ the background thread
    def _ensure_thread(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="softarm-flight-recorder", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        while True:
            self._wake.wait(0.1)
            self._wake.clear()
            stop = self._stop
            self._dump_ready(final=stop)
            if stop:
                return

    def _dump_ready(self, final: bool = False) -> None:
        while True:
            with self._lock:
                if not self._pending or (self.count < self._pending[0].end and not final):
                    return
                ev = self._pending.pop(0)
                self._next_end = self._pending[0].end if self._pending else NEVER
                self._writing += 1
            try:
                self._write(ev)
            except Exception as exc:  # noqa: BLE001 - a full disk must not take the service down
                self.errors += 1
                log.error("flight recorder: dump for %r failed: %s", ev.reason, exc)
            finally:
                with self._lock:
                    self._writing -= 1

    def window(self, ev_index: int, end: int | None = None) -> tuple[dict[str, NDArray[Any]], bool]:
        """Copy samples ``[ev_index - pre, min(end, count))`` out of the ring; also whether it was torn."""
        stop = min(self.count if end is None else end, self.count)
        start = max(0, ev_index - self.pre, stop - self.capacity)
        pos = np.arange(start, stop) % self.capacity
        data: dict[str, NDArray[Any]] = {"index": self.index[pos], "t": self.t[pos], "state": self.state[pos]}
        for name, arr in (*self.vec.items(), *self.pair.items()):
            data[name] = arr[pos]
        torn = self.count - self.capacity >= start  # the writer reached the window's start while we copied
        torn = torn or not np.array_equal(data["index"], np.arange(start, stop))
        return data, bool(torn)

    def _write(self, ev: _Event) -> None:
        data, torn = self.window(ev.index, ev.end)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime(ev.wall))
        slug = re.sub(r"[^A-Za-z0-9]+", "-", ev.reason).strip("-")[:40] or "fault"
        base = self.out_dir / f"flight-{stamp}-{ev.index:010d}-{slug}"
        idx = data["index"]
        side = {
            "format": "softarm-flight-recorder", "version": FORMAT_VERSION,
            "reason": ev.reason, "also": ev.also, "trigger_index": ev.index, "trigger_t": ev.t,
            "trigger_unix": round(ev.wall, 6), "rate_hz": self.rate_hz,
            "pre_samples": self.pre, "post_samples": self.post,
            "first_index": int(idx[0]) if idx.size else None, "last_index": int(idx[-1]) if idx.size else None,
            "samples": int(idx.size), "complete": int(idx.size) == self.pre + self.post and not torn,
            "torn": torn, "state_names": self.state_names,
            "fields": {"index": "sample number", "t": "s (loop clock)", "state": "code into state_names",
                       "q": "rad", "qd": "rad/s", "q_ref": "rad", "tau": "N m", "f_r": "N m",
                       "p_cmd": "bar [agonist, antagonist]", "p_meas": "bar [agonist, antagonist]", "pt": "bar"},
            "npz": base.name + ".npz",
        }
        npz = base.with_suffix(".npz")
        _atomic_write(npz, lambda f: np.savez(f, **data))  # type: ignore[arg-type]
        _atomic_write(base.with_suffix(".json"), lambda f: f.write(json.dumps(side, indent=1).encode()))
        self.dumps.append(npz)
        log.warning("flight recorder: %d samples around %r written to %s", idx.size, ev.reason, npz)
        self._prune()

    def _prune(self) -> None:
        while len(self.dumps) > self.max_dumps:
            old = self.dumps.pop(0)
            for p in (old, old.with_suffix(".json")):
                with contextlib.suppress(OSError):
                    p.unlink()

    # ------------------------------------------------------------------ shutdown
    def close(self, timeout: float = 5.0) -> None:
        """Write any open dump now (with the post-fault samples recorded so far) and stop the thread."""
        self._stop = True
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        elif self._pending:
            self._dump_ready(final=True)

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until every dump whose post window is complete has been written (tests, shutdown)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                busy = self._writing > 0 or any(self.count >= e.end for e in self._pending)
            if not busy:
                return True
            self._wake.set()
            time.sleep(0.01)
        return False


def _atomic_write(path: Path, write: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    with contextlib.suppress(OSError):  # make the rename durable too
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class ServiceTap:
    """Feeds a :class:`FlightRecorder` from a ``ControllerService`` at the end of each cycle and triggers it
    when the supervisor enters one of ``trigger_states`` (default: fault).

    Reads the service's working arrays by name (estimator, trajectory, tau, f_r, p_cmd_*, p_meas_*, pt);
    the one call the loop makes is :meth:`after_cycle`.
    """

    def __init__(self, recorder: FlightRecorder, service: Any,
                 trigger_states: Sequence[State] = (State.FAULT,)) -> None:
        self.recorder = recorder
        self.service = service
        self.codes = {st: i for i, st in enumerate(State)}  # the order ControllerService's STATE_CODES uses
        self.trigger_states = frozenset(trigger_states)
        self._last: State | None = None
        if not recorder.state_names:
            recorder.state_names = [st.value for st in State]

    def after_cycle(self, now: float) -> None:
        s = self.service
        st = s.supervisor.state
        self.recorder.record(now, self.codes[st], s.estimator.q, s.estimator.qd, s.trajectory.q_ref, s.tau, s.f_r,
                             s.p_cmd_ag, s.p_cmd_ant, s.p_meas_ag, s.p_meas_ant, s.pt)
        if st is not self._last:
            if st in self.trigger_states and self._last is not None:
                self.recorder.trigger(f"{st.value}: {s.supervisor.reason}", now)
            self._last = st
