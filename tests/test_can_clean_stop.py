"""Clean stop: on ``--duration`` or SIGTERM the service sends the safe setpoints and NMT STOP right after its
last cycle, before any board's watchdog can trip — 0 EMCY in 20 of 20 stops (docs/can-protocol.md)."""

from __future__ import annotations

import itertools
import os
import signal
import threading
import time
from typing import Any

import pytest

from controller.config import config_from_dict
from controller.service.realtime import run_service
from drivers.can import BoardState, open_bus
from drivers.can import protocol as p
from sim.boards.board import SimBoards
from sim.boards.fake_plant import FakePlant
from sim.boards.realtime import run_realtime

pytestmark = pytest.mark.realtime
_channels = itertools.count()
RUNS = 20


def test_twenty_clean_stops_send_no_emcy() -> None:
    ch = f"test-clean-stop-{os.getpid()}-{next(_channels)}"
    cfg = config_from_dict({"bus": {"channel": ch}, "loop": {"rt_priority": 0, "lock_memory": False},
                            "perception": {"enabled": False}})  # no camera in this rig
    box: list[SimBoards] = []
    stop_boards = threading.Event()

    def setup(boards: SimBoards, *_: Any) -> None:
        box.append(boards)

    th = threading.Thread(target=run_realtime, kwargs={"cfg": cfg, "stop": stop_boards, "setup": setup,
                                                        "plant_factory": lambda c: FakePlant()}, daemon=True)
    th.start()
    spy = open_bus("virtual", ch, cfg.bus.bitrate)
    emcy_ids = {p.EMCY_BASE + n for n in (1, 2, 3, 10)}
    emcys: list[tuple[float, int]] = []  # (arrival, node) of every EMCY that is not an error reset
    spying = threading.Event()

    def spy_loop() -> None:
        while not spying.is_set():
            m = spy.recv(0.01)
            if m is not None and m.arbitration_id in emcy_ids and (m.data[0] or m.data[1]):
                emcys.append((time.monotonic(), m.arbitration_id - p.EMCY_BASE))

    spy_th = threading.Thread(target=spy_loop, daemon=True)
    spy_th.start()
    results: list[dict[str, Any]] = []
    try:
        deadline = time.monotonic() + 5.0
        while not box and time.monotonic() < deadline:
            time.sleep(0.01)
        boards = box[0]
        i = 0
        while sum(r["obeyed"] > 0 for r in results) < RUNS and i < RUNS + 10:
            cmds0 = boards.counters["cmd_ok"]
            how = "sigterm" if i % 2 else "duration"
            timer = None
            svc_box: list[Any] = []
            if how == "sigterm":  # the real handler: run_service installs it on this (the main) thread
                timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGTERM))
                timer.start()
            status = run_service(cfg, duration=None if how == "sigterm" else 0.5, telemetry=False,
                                 on_started=svc_box.append)
            if timer is not None:
                timer.join()
            last_cycle = svc_box[0].stats.last_wake  # monotonic: the last cycle, after which the stop goes out
            time.sleep(3 * cfg.boards.watchdog_timeout_ms / 1000.0)  # any watchdog the stop missed trips by now
            after = [n for t, n in emcys if t >= last_cycle]
            during = [n for t, n in emcys if t < last_cycle]  # a stall of the loaded host mid-run, not the stop
            emcys.clear()
            results.append({"how": how, "emcy_after_stop": len(after), "emcy_during_run": len(during),
                            "states": {n: boards.state(n) for n in (1, 2, 3, 10)},
                            "obeyed": boards.counters["cmd_ok"] - cmds0, "state": status["state"]})
            i += 1
    finally:
        spying.set()
        spy_th.join(2.0)
        stop_boards.set()
        th.join(5.0)
        spy.shutdown()
    print("clean stops:", [(r["how"], r["emcy_after_stop"], r["emcy_during_run"], r["state"]) for r in results])
    # a run counts when its boards were operational and obeying its commands (their watchdogs armed when it
    # stopped); on a host loaded enough that a run never got the boards started, another run replaces it
    armed = [r for r in results if r["obeyed"] > 0]
    assert len(armed) == RUNS, results
    assert sum(r["emcy_after_stop"] for r in armed) == 0, armed
    assert all(set(r["states"].values()) == {BoardState.STOPPED} for r in armed), armed
