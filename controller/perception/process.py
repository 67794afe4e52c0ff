"""Perception in its own process, so the loop's process never decodes a depth frame or runs eq. 2.

In one process the loop thread shares the GIL with the perception worker's Python parts and with every
Zenoh callback that carries a depth frame (a refused 32 MiB frame alone cost the loop 180–290 ms). Here:

- the **perception process** (``multiprocessing`` *spawn*; its Zenoh session opened after it starts)
  subscribes to the camera's depth key, maps each frame with the ordinary :class:`PerceptionWorker`
  (self-filter at the capture-time q read from the loop's :class:`QHistory` in shared memory), publishes
  the monitoring picture, and writes each snapshot into a :class:`SnapshotChannel`, then sends one byte
  on a pipe;
- in the **loop process** a receiver thread blocks on that pipe (GIL released), copies the snapshot out
  of shared memory, runs the C-Force's ``prepare`` on it (the C-Force's own state — cluster tracking
  across snapshots — lives with the C-Force, in the loop process) and swaps it in for :meth:`latest`.

The loop itself only writes (t, q) into the shared ring each cycle (a few stores) and reads a reference.
A perception process that dies stops the snapshots: vision goes stale by age, the fallback acts
(docs/supervisor.md), and the process is restarted after ``RESTART_AFTER_S``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import multiprocessing as mp
import os
import threading
import time
from collections.abc import Callable
from typing import Any

from controller.config import Config, config_from_dict, dump_config
from controller.perception.child_process import ordinary_scheduling, stop_child
from controller.perception.cobstacle import CObstacleSnapshot, Prepare, run_prepare
from controller.perception.precompute import geometry_from_config
from controller.perception.shm import ChannelLayout, QHistory, SnapshotChannel
from drivers.camera.wire import depth_key

log = logging.getLogger(__name__)
STATUS_PERIOD_S = 0.5
RESTART_AFTER_S = 2.0
READY_TIMEOUT_S = 600.0  # a fresh install builds the arm depth index first (minutes at 64^3)


def _child_main(cfg_text: str, hist_name: str, hist_size: int, channel_name: str, shape: tuple[int, ...],
                conn: Any, publish_picture: bool, zenoh_config_file: str | None) -> None:
    """Entry point of the perception process (spawned: a fresh interpreter, nothing inherited).

    ``conn`` is one end of a socket pair: this side sends ``r`` once ready and ``s`` per snapshot; the parent
    sends ``q`` to stop, and its death (EOF) stops the child too — no orphaned perception process. No
    ``multiprocessing.Event``: a process killed inside one leaves its lock held for everyone else."""
    import yaml

    from controller.perception.worker import PerceptionWorker
    from drivers.zenoh_session import open_session

    logging.basicConfig(level=logging.INFO, format="%(asctime)s perception[%(process)d] %(levelname)s %(message)s")
    cfg = config_from_dict(yaml.safe_load(cfg_text))
    _schedule(cfg.perception.cpu_affinity, cfg.perception.nice)  # before any thread: they inherit it
    hist = QHistory.attach(hist_name, hist_size, len(cfg.robot.links))
    channel = SnapshotChannel.attach(channel_name, ChannelLayout(shape))

    class ChannelWorker(PerceptionWorker):
        def process(self, item: Any) -> CObstacleSnapshot | None:
            snap = super().process(item)
            if snap is not None:
                try:
                    channel.write(snap)
                except ValueError:  # a snapshot that does not fit is an error the parent sees in stats
                    self.errors += 1
                    log.exception("snapshot not published")
                    return snap
                with contextlib.suppress(OSError):
                    conn.send_bytes(b"s")
            return snap

    session = open_session(mode="client", listen=[], connect=child_endpoints(cfg), config_file=zenoh_config_file)
    worker = ChannelWorker(cfg, session=session, q_at=lambda t: hist.at(t), publish_picture=publish_picture)
    warm = worker.warm_up()
    cpu0 = time.process_time()
    worker.start()
    channel.write_status({"warm_up_s": warm, "pid": mp.current_process().pid})
    conn.send_bytes(b"r")
    try:
        while True:
            try:
                if conn.poll(STATUS_PERIOD_S):
                    break  # "q", or anything: the parent wants us gone
            except (EOFError, OSError):
                break  # the parent is gone
            # process CPU (every thread: Zenoh's too) since start, against frames_processed: the whole cost
            channel.write_status({**worker.stats(), "warm_up_s": warm, "alive_at": time.monotonic(),
                                  "process_cpu_s": time.process_time() - cpu0,
                                  "process_nice": float(os.getpriority(os.PRIO_PROCESS, 0))})
    finally:
        worker.stop()
        with contextlib.suppress(Exception):
            session.close()
        channel.close()
        hist.close()


def _schedule(cpus: tuple[int, ...], nice: int) -> None:
    """The perception process below the loop: its own CPUs if configured, and a nice value (never SCHED_FIFO:
    a frame's work must never preempt the loop thread). A restart is spawned from the SCHED_FIFO receiver
    thread and would inherit its policy: the ordinary scheduler first (lowering it needs no privilege)."""
    why = ordinary_scheduling()
    if why:
        log.warning("perception: SCHED_OTHER refused (%s)", why)
    if cpus:
        try:
            os.sched_setaffinity(0, set(cpus))
        except (AttributeError, OSError, ValueError) as exc:
            log.warning("perception: CPU affinity %s refused (%s)", sorted(cpus), exc)
    set_nice(nice)


def set_nice(nice: int) -> str:
    """This process's nice value set to ``nice`` (absolute: a restart spawned by a process at another value
    gets the same). Returns why it could not, or ``""`` (a warning is logged: perception runs, at the
    inherited priority)."""
    try:
        if os.getpriority(os.PRIO_PROCESS, 0) != nice:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError as exc:
        why = (f"{exc}; below 0 needs root, CAP_SYS_NICE or RLIMIT_NICE (systemd: LimitNICE=), "
               f"or set perception.nice: 0")
        log.warning("perception: nice %d refused (%s)", nice, why)
        return why
    return ""


def child_endpoints(cfg: Config) -> list[str]:
    """Where the perception process connects, as a Zenoh *client*: the controller's own listener when it has one
    (a peer routes for its clients, so the camera's frames reach the child through the controller's Zenoh runtime
    — Rust threads, never the loop's GIL), else the controller's connect endpoints (the router or camera it
    dials). A wildcard listen address is dialled on loopback."""
    z = cfg.zenoh
    eps = [e.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:") for e in z.listen] or list(z.connect)
    return eps


class PerceptionProcess:
    """The perception worker's face (``start``/``stop``/``warm_up``/``latest``/``vision_stale``/``stats``) with
    the work done in a child process. ``prepare`` runs on this process's receiver thread, before the swap."""

    def __init__(self, cfg: Config, prepare: Prepare, q_history: QHistory, *, publish_picture: bool = False,
                 zenoh_config_file: str | None = None, clock: Callable[[], float] = time.monotonic,
                 thread_setup: Callable[[], object] | None = None) -> None:
        """``zenoh_config_file``: the child's own Zenoh config (its login to the controller's session:
        ``controller.service.internal_peer``); None = no credentials. ``thread_setup`` runs first on the
        receiver thread (the service makes it SCHED_FIFO below the loop: it takes the GIL 30 times a second,
        and a GIL holder preempted by an ordinary process would stall the loop for a timeslice)."""
        if q_history.shm is None:
            raise ValueError("PerceptionProcess needs a shared-memory QHistory (QHistory.create)")
        self.cfg = cfg
        self.key = depth_key(cfg.zenoh.robot, cfg.camera.name)
        self._prepare = prepare
        self._hist = q_history
        self._publish_picture = publish_picture
        self._zenoh_config_file = zenoh_config_file
        self.clock = clock
        self._thread_setup = thread_setup
        geom, _ = geometry_from_config(cfg)
        self._axes = geom.axes
        self._layout = ChannelLayout(tuple(len(a) for a in geom.axes))
        self._channel = SnapshotChannel.create(self._layout)
        self._ctx = mp.get_context("spawn")
        self._proc: Any = None
        self._conn: Any = None
        self._ready: CObstacleSnapshot | None = None
        self._seen = 0
        self._last_frame_clock: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.prepare_errors = 0
        self.restarts = 0
        self.received = 0
        self._died_at: float | None = None
        self._final_status: dict[str, Any] = {}

    # ------------------------------------------------------------------ lifecycle

    def _spawn(self) -> None:
        mine, theirs = self._ctx.Pipe(duplex=True)
        hist = self._hist
        proc = self._ctx.Process(
            target=_child_main, name="softarm-perception", daemon=True,
            args=(dump_config(self.cfg), hist.name, hist.size, self._channel.name, self._layout.shape, theirs,
                  self._publish_picture, self._zenoh_config_file))
        proc.start()
        theirs.close()  # the child's end: EOF here when the child dies
        self._proc, self._conn = proc, mine

    def warm_up(self) -> float:
        """Start the perception process and wait until its kernels are warm (and its index loaded or built).
        Returns the seconds it took. Raises RuntimeError when the process dies or does not get ready."""
        t0 = time.perf_counter()
        if self._proc is None:
            self._spawn()
            conn = self._conn
            while True:
                try:
                    if conn.poll(0.2) and conn.recv_bytes() == b"r":
                        break
                except (EOFError, OSError):
                    code = self._proc.exitcode if self._proc is not None else None
                    self._kill()
                    raise RuntimeError(f"perception process exited (code {code}) while starting") from None
                if time.perf_counter() - t0 > READY_TIMEOUT_S:
                    self._kill()
                    raise RuntimeError(f"perception process not ready after {READY_TIMEOUT_S:.0f} s")
        return time.perf_counter() - t0

    def start(self) -> None:
        if self._proc is None:
            self.warm_up()
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="perception-rx", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._kill()
        self._final_status = self._channel.read_status()  # what stats() reports after the stop
        self._channel.close()

    def _kill(self) -> None:
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        stop_child(proc, conn, 5.0)

    # ------------------------------------------------------------------ receiver thread

    def _run(self) -> None:
        if self._thread_setup is not None:
            try:
                self._thread_setup()
            except Exception:  # noqa: BLE001 - a scheduling refusal must not stop perception
                log.exception("perception receiver thread set-up failed")
        dead = False
        while not self._stop.is_set():
            conn = self._conn
            if conn is None or dead or self._proc is None or not self._proc.is_alive():
                if self._supervise_child():
                    dead = False
                self._stop.wait(0.1)
                continue
            try:
                if not conn.poll(0.1):  # blocks in the kernel: the GIL is free for the loop
                    continue
                while conn.poll(0):
                    conn.recv_bytes()
            except (EOFError, OSError):
                dead = True  # the child died: its end closed
                continue
            self._take()

    def _take(self) -> None:
        count, snap = self._channel.read(self._axes, after=self._seen)
        if snap is None:
            return
        self._seen = count
        self.received += 1
        if not run_prepare(self._prepare, snap):
            self.prepare_errors += 1
        self._ready = snap  # the swap the loop sees, after the heavy work
        self._last_frame_clock = self.clock()

    def _supervise_child(self) -> bool:
        """A dead perception process is restarted (vision is stale meanwhile, by age); True once it is."""
        if self._stop.is_set():
            return False
        now = time.monotonic()
        if self._died_at is None:
            code = self._proc.exitcode if self._proc is not None else None
            log.error("perception process gone (exit code %s): vision goes stale; restarting in %.0f s", code,
                      RESTART_AFTER_S)
            self._died_at = now
            return False
        if now - self._died_at < RESTART_AFTER_S:
            return False
        self._kill()
        self._died_at = None
        try:
            self.warm_up()
        except RuntimeError:
            log.exception("perception process restart failed")
            return False
        self.restarts += 1
        log.warning("perception process restarted (%d)", self.restarts)
        return True

    # ------------------------------------------------------------------ output (any thread; the loop)

    def latest(self) -> CObstacleSnapshot | None:
        return self._ready

    def vision_stale(self, now: float | None = None) -> bool:
        """True when no snapshot arrived within ``perception.stale_after_ms`` (or none yet)."""
        if self._last_frame_clock is None:
            return True
        t = self.clock() if now is None else now
        return (t - self._last_frame_clock) * 1e3 > self.cfg.perception.stale_after_ms

    def frame_age(self, now: float | None = None) -> float | None:
        s = self._ready
        return None if s is None else (self.clock() if now is None else now) - s.stamp

    def stats(self) -> dict[str, float]:
        out: dict[str, float] = {}
        status = self._final_status if self._channel.closed else self._channel.read_status()
        for k, v in status.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool) and k not in ("pid", "alive_at"):
                out[k] = float(v)
        out["vision_stale"] = float(self.vision_stale())
        out["process_alive"] = float(self._proc is not None and self._proc.is_alive())
        out["process_restarts"] = float(self.restarts)
        out["snapshots_received"] = float(self.received)
        out["prepare_errors"] = float(self.prepare_errors)
        age = self.frame_age()
        if age is not None:
            out["frame_age_ms"] = 1e3 * age
        s = self._ready
        if s is not None:
            out["min_distance_m"] = math.nan if s.min_distance_m is None else float(s.min_distance_m)
        return out
