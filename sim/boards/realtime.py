"""The simulated boards and a plant on the configured bus, on wall-clock time (``softarm sim plant``).

Two loops: the plant thread steps the physics at absolute deadlines (``PLANT_WAKE_S`` apart, stepping by
the wall time actually elapsed, so plant time tracks the wall clock; a stall longer than
``MAX_STEP_S`` is counted and not caught up); the board loop blocks on the bus and answers every frame as
it arrives. A lock serialises plant access. Before a frame is handled the plant is brought up to the wall
time of its arrival (:class:`PlantClock`), so a SYNC samples the arm *at the SYNC* — as a real encoder board
latches its counters when the SYNC arrives — and a valve command starts at its own arrival time; sampling
the state of the plant thread's last step instead made the sample instant wander by up to a physics period
plus the thread's wake-up jitter, which the contact observer read as an external torque (docs/safety.md).

``log_path`` records every frame on the bus through a second
bus handle with python-can's :class:`can.Logger` (format by extension: .asc, .blf, .log, .csv, ...).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can

from controller.config import Config
from controller.service.boards_layout import layout_from_config
from controller.service.gc_watch import GcWatch
from drivers.can import open_bus
from sim.boards.board import SimBoards
from sim.plant.interface import PlantIO

log = logging.getLogger(__name__)

LOG_SUFFIXES = (".asc", ".blf", ".log", ".csv")
MAX_STEP_S = 0.02
#: The plant thread wakes at most this often. It only keeps plant time current between frames: every frame's
#: handling advances the plant to its arrival first (PlantClock), and the physics always integrates in fixed
#: substeps of the physics period whatever the span of one advance. Waking at 1 kHz cost the simulated boards
#: ~10 % of a core for nothing the controller could see (the demo shares two cores with perception).
PLANT_WAKE_S = 0.004
STALLS_KEPT = 20
Setup = Callable[[SimBoards, PlantIO, threading.Lock, can.BusABC], Callable[[], None] | None]


@dataclass
class RunSummary:
    wall_s: float = 0.0
    plant_time_s: float = 0.0
    frames_handled: int = 0
    plant_steps: int = 0
    plant_stalls: int = 0
    #: the longest stalls (ms, at most STALLS_KEPT): their length says what stopped the process — ~50 ms is the
    #: kernel's RT throttling (docs/deploy.md "RT throttling"), a few ms the host
    stall_ms: list[float] = field(default_factory=list)
    gc: dict[str, object] = field(default_factory=dict)  # the process's garbage collections (GcWatch)
    board_counters: dict[str, int] = field(default_factory=dict)


def default_plant(cfg: Config) -> PlantIO:
    from sim.plant.arm import SoftArmPlant  # pymunk: imported only when a real plant is wanted

    return SoftArmPlant(cfg, record_history=False)


class PlantClock:
    """Advances the plant by the wall time elapsed since it was last advanced (call with the plant lock held).

    Both loops use it: the plant thread at its deadlines, the board loop at every frame's arrival. A gap
    longer than ``MAX_STEP_S`` (a stall) is counted and not caught up."""

    def __init__(self, plant: PlantIO, summary: RunSummary) -> None:
        self.plant, self.summary = plant, summary
        self.last = time.monotonic()

    def advance(self, now: float) -> None:
        dt = now - self.last
        if dt <= 0.0:
            return
        self.last = now
        if dt > MAX_STEP_S:
            self.summary.plant_stalls += 1
            kept = self.summary.stall_ms
            kept.append(round(dt * 1e3, 1))
            if len(kept) > STALLS_KEPT:
                kept.remove(min(kept))
            dt = MAX_STEP_S
        self.plant.step(dt)


def _plant_loop(clock: PlantClock, lock: threading.Lock, period: float, stop: threading.Event,
                summary: RunSummary) -> None:
    deadline = time.monotonic() + period
    while not stop.is_set():
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        with lock:
            now = time.monotonic()  # under the lock: the board loop may have advanced the plant meanwhile
            clock.advance(now)
        summary.plant_steps += 1
        deadline += period
        if deadline <= now:  # overrun: skip ahead, never burst
            deadline = now + period


def _recv_now(bus: can.BusABC) -> can.Message | None:
    try:
        return bus.recv(0.0)
    except (can.CanError, OSError):
        return None


def run_realtime(cfg: Config, *, duration: float | None = None, log_path: str | Path | None = None,
                 plant_factory: Callable[[Config], PlantIO] = default_plant,
                 stop: threading.Event | None = None, bus_kwargs: dict[str, object] | None = None,
                 setup: Setup | None = None) -> RunSummary:
    """Run until ``duration`` seconds passed, ``stop`` is set, or Ctrl-C; the log is closed cleanly.

    ``setup(boards, plant, lock, bus)`` runs once before the loops start (e.g. the fault-injection channel
    of sim/faults/control.py); whatever it returns is called at shutdown, before the bus closes."""
    if log_path is not None and Path(log_path).suffix.lower() not in LOG_SUFFIXES:
        raise ValueError(f"--log {log_path}: use one of {', '.join(LOG_SUFFIXES)}")
    stop = stop or threading.Event()
    kw = bus_kwargs or {}
    layout = layout_from_config(cfg)
    plant = plant_factory(cfg)
    bus = open_bus(cfg.bus.interface, cfg.bus.channel, cfg.bus.bitrate, fd=cfg.bus.fd, **kw)
    log_bus: can.BusABC | None = None
    notifier: can.Notifier | None = None
    if log_path is not None:
        log_bus = open_bus(cfg.bus.interface, cfg.bus.channel, cfg.bus.bitrate, fd=cfg.bus.fd, **kw)
        notifier = can.Notifier(log_bus, [can.Logger(str(log_path))], timeout=0.05)
    boards = SimBoards(bus, plant, layout)
    lock = threading.Lock()
    cleanup = setup(boards, plant, lock, bus) if setup is not None else None
    summary = RunSummary()
    period = max(1.0 / cfg.plant.physics_rate_hz, PLANT_WAKE_S)
    clock = PlantClock(plant, summary)
    plant_thread = threading.Thread(target=_plant_loop, args=(clock, lock, period, stop, summary),
                                    name="softarm-plant", daemon=True)
    t0 = time.monotonic()
    gcw = GcWatch().install()
    plant_thread.start()
    try:
        with lock:
            boards.process(0.0)  # boot-up heartbeats
        while not stop.is_set():
            now = time.monotonic() - t0
            if duration is not None and now >= duration:
                break
            with lock:
                wait = min(0.005, max(0.0, boards.next_deadline() - now))
            msg = bus.recv(wait)
            with lock:
                while msg is not None:  # this frame and every one already waiting (a backlog after a stall)
                    mono = time.monotonic()
                    clock.advance(mono)  # the frame acts on (a SYNC samples) the plant as of its handling
                    boards.handle(msg, mono - t0)
                    summary.frames_handled += 1
                    msg = _recv_now(bus)
                boards.tick(time.monotonic() - t0)
    except KeyboardInterrupt:
        log.info("interrupted")
    finally:
        stop.set()
        plant_thread.join(timeout=2.0)
        summary.wall_s = time.monotonic() - t0
        summary.plant_time_s = plant.time
        summary.board_counters = dict(boards.counters)
        summary.gc = gcw.as_dict()
        gcw.remove()
        if cleanup is not None:
            cleanup()
        time.sleep(0.05)  # let the logger see the last frames
        if notifier is not None:
            notifier.stop()  # stops (flushes and closes) the logger too
        if log_bus is not None:
            log_bus.shutdown()
        bus.shutdown()
    return summary
