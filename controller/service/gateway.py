"""The loop's process's side of the command gateway process (``zenoh.gateway: process``, the default).

Commands and status queries are parsed and validated in their own process (controller/service/gateway_child.py),
so no peer's bytes are ever parsed where the loop runs, and no parse can hold the loop's GIL. This side:

- spawns the gateway process (``multiprocessing`` *spawn*; it opens its own Zenoh session after it starts, with
  a per-run identity — controller/service/internal_peer.py) and waits until its endpoints are declared;
- runs one receiver thread (SCHED_FIFO just below the loop, like the perception receiver, so it is never
  preempted while it holds the GIL) that blocks on the pipe with the GIL released and, per fixed-size record
  (controller/service/gateway_wire.py): re-checks and decodes it into a :class:`Command`, submits it to the
  loop's queue (the loop never touches the pipe), and for a ``get`` sends back the loop's verdict once its
  :class:`ReplySlot` is filled — or, after :data:`QUERY_WAIT_S`, claims the slot and answers "not applied";
- writes the status record on request (the service's status as JSON into shared memory; at most one build
  per :data:`STATUS_MIN_INTERVAL_S`, one build answers every query waiting for it) and the supervisor state;
- sees the gateway process die (EOF on the pipe), reports it (log, ``status.gateway``, ``telemetry/loop``),
  refuses the gets it was waiting on (their slots claimed: not applied later) and restarts it after
  :data:`RESTART_AFTER_S`. The loop runs on meanwhile: no command arrives, nothing else changes.
"""

from __future__ import annotations

import contextlib
import json
import logging
import multiprocessing as mp
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from controller.config import dump_config
from controller.perception.child_process import stop_child
from controller.service.gateway_child import QUERY_WAIT_S, gateway_main, policy_names
from controller.service.gateway_wire import (
    MAX_MESSAGE,
    GatewayShm,
    RecordError,
    decode_command,
    decode_seq,
    encode_seq,
    encode_verdict,
)
from controller.service.service import ControllerService, ReplySlot

log = logging.getLogger(__name__)
RESTART_AFTER_S = 1.0
READY_TIMEOUT_S = 60.0
IDLE_WAIT_S = 0.1  # the receiver's wait with nothing pending (it still wakes for a record at once)
BUSY_WAIT_S = 0.002  # with a get waiting for the loop's verdict or a status record due
LOOP_SUMMARY_MAX_AGE_S = 1.5  # the loop percentiles in a status record are at most this old (the costly part)
STATUS_MIN_INTERVAL_S = 0.1  # at most 10 status builds a second in the loop's process, however many queries
MAX_PER_WAKE = 64


class GatewayProcess:
    """The gateway process, supervised; ``stats()``, ``rejected``/``rejected_by`` for telemetry and status."""

    def __init__(self, svc: ControllerService, *, zenoh_config_file: str | None = None,
                 thread_setup: Callable[[], object] | None = None) -> None:
        self.svc = svc
        self.cfg = svc.cfg
        self.policies = policy_names(svc.cfg)
        self.limits = np.asarray(svc.arm.limits, dtype=float)
        self._zenoh_config_file = zenoh_config_file
        self._thread_setup = thread_setup
        self._ctx = mp.get_context("spawn")
        self.shm = GatewayShm.create()
        self._proc: Any = None
        self._conn: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending: dict[int, tuple[ReplySlot, str, float]] = {}  # token -> slot, op, deadline
        self._status_wanted = 0
        self._status_done = 0
        self._status_at = -1e9
        self._loop_summary: dict[str, Any] | None = None
        self._loop_summary_at = -1e9
        self._state = ""
        self._died_at: float | None = None
        self._carried: Counter[str] = Counter()  # refusals counted by gateway processes that have died
        self._carried_n = 0
        self._last_stats: dict[str, Any] = {}
        self.restarts = 0
        self.deaths = 0
        self.records = 0
        self.bad_records = 0
        self.verdicts = 0
        self.status_builds = 0
        self.status_max_cpu_s = 0.0
        self._status_cpu: list[float] = []  # the last 32 builds' CPU times (the max alone may be a one-off)
        self.rx_max_cpu_s = 0.0

    # ------------------------------------------------------------------ lifecycle
    def _spawn(self) -> None:
        """Started on the ordinary scheduler: a child forked from the SCHED_FIFO receiver thread (a restart)
        would otherwise import and start up at real-time priority, above every ordinary process."""
        from controller.service.rt import current_policy, restore_policy

        mine, theirs = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=gateway_main, name="softarm-gateway", daemon=True,
                                 args=(dump_config(self.cfg), self.shm.name, theirs, self._zenoh_config_file))
        saved = current_policy()
        if saved is not None and saved[0] != 0:
            restore_policy((0, 0))  # SCHED_OTHER for the fork; put back right after
        try:
            proc.start()
        finally:
            if saved is not None and saved[0] != 0:
                restore_policy(saved)
        theirs.close()
        self._proc, self._conn = proc, mine

    def _await_ready(self) -> None:
        t0 = time.monotonic()
        conn = self._conn
        while True:
            try:
                if conn.poll(0.2) and conn.recv_bytes(MAX_MESSAGE) == b"r":
                    return
            except (EOFError, OSError):
                code = self._proc.exitcode if self._proc is not None else None
                self._kill()
                raise RuntimeError(f"command gateway process exited (code {code}) while starting") from None
            if time.monotonic() - t0 > READY_TIMEOUT_S or (self._stop.is_set() and self._thread is not None):
                self._kill()  # not ready in time, or the service stops while a restart waits for it
                raise RuntimeError(f"command gateway process not ready after {time.monotonic() - t0:.0f} s")

    def start(self) -> float:
        """Spawn the gateway process, wait until it serves, start the receiver thread; returns seconds taken."""
        t0 = time.perf_counter()
        self._write_state()
        with contextlib.suppress(Exception):  # the first status build imports and warms up (~10 ms): not later
            json.dumps(self.svc.status())
        self._spawn()
        self._await_ready()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="softarm-gateway-rx", daemon=True)
        self._thread.start()
        return time.perf_counter() - t0

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._thread = None
        self._kill()
        self._refuse_pending("the service is stopping")
        self._last_stats = self.shm.read_stats() or self._last_stats
        self.shm.close()

    def _kill(self) -> None:
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        stop_child(proc, conn, 3.0)

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    # ------------------------------------------------------------------ receiver thread
    def _run(self) -> None:
        if self._thread_setup is not None:
            try:
                self._thread_setup()
            except Exception:  # noqa: BLE001 - a scheduling refusal must not stop the gateway
                log.exception("gateway receiver thread set-up failed")
        while not self._stop.is_set():
            conn = self._conn
            if conn is None or not self.alive:
                self._supervise()
                self._stop.wait(0.1)
                continue
            busy = bool(self._pending) or self._status_wanted > self._status_done
            try:
                if conn.poll(BUSY_WAIT_S if busy else IDLE_WAIT_S):  # blocks in the kernel: the GIL is free
                    c0 = time.thread_time()
                    for _ in range(MAX_PER_WAKE):
                        self._handle(conn.recv_bytes(MAX_MESSAGE))
                        if not conn.poll(0):
                            break
                    self.rx_max_cpu_s = max(self.rx_max_cpu_s, time.thread_time() - c0)
                now = time.monotonic()
                if self._pending:
                    self._answer_pending(now)
                if self._status_wanted > self._status_done and now - self._status_at >= STATUS_MIN_INTERVAL_S:
                    self._write_status(now)
                self._write_state()
            except (EOFError, OSError) as exc:  # the gateway died, or sent a message longer than any record
                if not self._stop.is_set():
                    log.error("command gateway process: %s", exc or type(exc).__name__)
                    self._kill_quietly()

    def _kill_quietly(self) -> None:
        proc = self._proc
        if proc is not None and proc.is_alive():
            proc.kill()
            proc.join(timeout=2.0)

    def _handle(self, msg: bytes) -> None:
        kind = msg[:1]
        try:
            if kind == b"C":
                token, cmd = decode_command(msg, self.policies, self.limits)
                self.records += 1
                slot = ReplySlot() if token else None
                self.svc.submit(cmd, slot)
                if slot is not None:
                    self._pending[token] = (slot, cmd.op, time.monotonic() + QUERY_WAIT_S)
            elif kind == b"S":
                self._status_wanted = max(self._status_wanted, decode_seq(msg))
            elif kind != b"r":
                raise RecordError(f"record kind {kind!r}")
        except RecordError as exc:
            self.bad_records += 1
            log.warning("command gateway: record refused: %s", exc)

    def _send(self, data: bytes) -> None:
        conn = self._conn
        if conn is None:
            return
        with contextlib.suppress(OSError, ValueError):  # the gateway is gone: seen on the next poll
            conn.send_bytes(data)

    def _answer_pending(self, now: float) -> None:
        for token, (slot, _op, deadline) in list(self._pending.items()):
            if slot.event.is_set():
                verdict = encode_verdict(token, slot.ok, slot.state, slot.reason)
            elif now >= deadline and slot.claim.acquire(blocking=False):  # the loop will now skip it
                verdict = encode_verdict(token, False, self.svc.supervisor.state.value,
                                         "the loop did not apply the command in time (is it running?); "
                                         "it will not be applied")
            else:
                continue
            del self._pending[token]
            self.verdicts += 1
            self._send(verdict)

    def _refuse_pending(self, why: str) -> None:
        """The gateway that waited for these is gone: claim them so the loop never applies them."""
        for slot, _op, _ in self._pending.values():
            slot.claim.acquire(blocking=False)
        if self._pending:
            log.warning("command gateway: %d command(s) it waited for are not applied (%s)", len(self._pending), why)
        self._pending.clear()

    def offer_loop_summary(self, summary: dict[str, Any]) -> None:
        """The telemetry publisher's ``stats.summary()`` (computed once a second on its thread anyway): a
        status record built within :data:`LOOP_SUMMARY_MAX_AGE_S` uses it and computes no percentiles."""
        self._loop_summary, self._loop_summary_at = summary, time.monotonic()

    def _write_status(self, now: float) -> None:
        c0 = time.thread_time()
        want = self._status_wanted
        try:
            stats = self.svc.stats
            if self._loop_summary is None or now - self._loop_summary_at > LOOP_SUMMARY_MAX_AGE_S:
                self._loop_summary, self._loop_summary_at = stats.summary(), now
            # the counters are always current (cheap); only the percentiles over the ring may be up to 1 s old
            loop = {**self._loop_summary, "cycles": stats.cycles, "overruns": stats.overruns,
                    "missed_periods": stats.missed_periods, "percentiles_age_s": round(now - self._loop_summary_at, 3)}
            st = self.svc.status(loop)
            st["gateway"] = self.stats()
            st["commands_rejected_by"] = self.rejected_by
            body = json.dumps(st).encode()
        except Exception as exc:  # noqa: BLE001 - a status query is always answered
            log.warning("status failed: %s", exc)
            body = json.dumps({"v": 1, "error": f"status unavailable ({type(exc).__name__})"}).encode()
        if len(body) > self.shm.status.capacity:
            body = json.dumps({"v": 1, "error": f"status of {len(body)} bytes does not fit the record",
                               "state": self.svc.supervisor.state.value}).encode()
        self.shm.status.write(body, tag=want)
        self._status_done, self._status_at = want, now
        self.status_builds += 1
        dc = time.thread_time() - c0
        self.status_max_cpu_s = max(self.status_max_cpu_s, dc)
        self._status_cpu = [*self._status_cpu[-31:], dc]
        self._send(encode_seq(b"s", want))

    def _write_state(self) -> None:
        state = self.svc.supervisor.state.value
        if state != self._state:
            self._state = state
            with contextlib.suppress(ValueError):
                self.shm.state.write(state.encode()[:64])

    def _supervise(self) -> None:
        """A dead gateway process is reported and restarted after :data:`RESTART_AFTER_S`."""
        if self._stop.is_set():
            return
        now = time.monotonic()
        if self._died_at is None:
            code = self._proc.exitcode if self._proc is not None else None
            self.deaths += 1
            log.error("command gateway process gone (exit code %s): no commands or status queries are served; "
                      "restarting in %.0f s", code, RESTART_AFTER_S)
            last = self.shm.read_stats()
            self._carried.update(last.get("rejected_by", {}))
            self._carried_n += int(last.get("rejected", 0))
            with contextlib.suppress(ValueError):
                self.shm.stats.write(b"{}")
                self.shm.status.write(b"", tag=0)  # the next process's first request must not find an old record
            self._refuse_pending("the gateway process died")
            self._status_wanted = self._status_done = 0
            self._died_at = now
            return
        if now - self._died_at < RESTART_AFTER_S:
            return
        self._kill()
        try:
            self._spawn()
            self._await_ready()
        except RuntimeError:
            log.exception("command gateway process restart failed")
            self._died_at = time.monotonic()
            return
        self._died_at = None
        self.restarts += 1
        log.warning("command gateway process restarted (%d)", self.restarts)

    # ------------------------------------------------------------------ figures (any thread)
    @property
    def rejected(self) -> int:
        return self._carried_n + int(self._child_stats().get("rejected", 0))

    @property
    def rejected_by(self) -> dict[str, int]:
        out = Counter(self._carried)
        out.update(self._child_stats().get("rejected_by", {}))
        return dict(out)

    def _child_stats(self) -> dict[str, Any]:
        return self._last_stats if self.shm.closed else self.shm.read_stats()

    def stats(self) -> dict[str, Any]:
        """The gateway process's counters (the longest input it handled, wall and CPU, per kind) and this
        side's: records received/refused, verdicts, status builds and the longest one's CPU time (what a status
        query costs the loop's process), the receiver's longest burst, the process's liveness and restarts."""
        child = dict(self._child_stats())
        child.pop("alive_at", None)
        for k in ("rejected", "rejected_by", "accepted"):
            child.pop(k, None)
        child.setdefault("handled", 0)
        child.setdefault("max_us", 0.0)
        child.setdefault("max_cpu_us", 0.0)
        child.setdefault("errors", 0)
        child.setdefault("pending", 0)
        child.update({"isolation": "process", "process_alive": self.alive, "restarts": self.restarts,
                      "deaths": self.deaths, "records": self.records, "bad_records": self.bad_records,
                      "verdicts": self.verdicts, "waiting": len(self._pending), "status_builds": self.status_builds,
                      "status_max_cpu_us": round(self.status_max_cpu_s * 1e6, 1),
                      "status_p50_cpu_us": round(float(np.median(self._status_cpu)) * 1e6, 1)
                      if self._status_cpu else 0.0,
                      "rx_max_cpu_us": round(self.rx_max_cpu_s * 1e6, 1)})
        return child
