"""Clean stop: on ``--duration`` or SIGTERM the service sends the safe setpoints and NMT STOP right after its
last cycle, before any board's watchdog can trip — 0 EMCY in 20 of 20 stops (docs/can-protocol.md)."""

from __future__ import annotations

import itertools
import os
import signal
import threading
import time
from typing import Any

import can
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
    cfg = config_from_dict({"bus": {"channel": ch}, "loop": {"rt_priority": 0, "lock_memory": False}})
    box: list[SimBoards] = []
    stop_boards = threading.Event()

    def setup(boards: SimBoards, *_: Any) -> None:
        box.append(boards)

    th = threading.Thread(target=run_realtime, kwargs={"cfg": cfg, "stop": stop_boards, "setup": setup,
                                                        "plant_factory": lambda c: FakePlant()}, daemon=True)
    th.start()
    spy = open_bus("virtual", ch, cfg.bus.bitrate)
    emcy_ids = {p.EMCY_BASE + n for n in (1, 2, 3, 10)}
    results: list[dict[str, Any]] = []
    try:
        deadline = time.monotonic() + 5.0
        while not box and time.monotonic() < deadline:
            time.sleep(0.01)
        boards = box[0]
        for i in range(RUNS):
            while spy.recv(0.0) is not None:
                pass
            trips0, cmds0 = boards.counters["watchdog_trips"], boards.counters["cmd_ok"]
            how = "sigterm" if i % 2 else "duration"
            timer = None
            if how == "sigterm":  # the real handler: run_service installs it on this (the main) thread
                timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGTERM))
                timer.start()
            status = run_service(cfg, duration=None if how == "sigterm" else 0.5, telemetry=False)
            if timer is not None:
                timer.join()
            t_stop = time.monotonic()
            emcy = 0
            while time.monotonic() - t_stop < 3 * cfg.boards.watchdog_timeout_ms / 1000.0:
                m: can.Message | None = spy.recv(0.01)
                if m is not None and m.arbitration_id in emcy_ids:
                    emcy += 1
            states = {n: boards.state(n) for n in (1, 2, 3, 10)}
            results.append({"how": how, "emcy": emcy, "trips": boards.counters["watchdog_trips"] - trips0,
                            "states": states, "obeyed": boards.counters["cmd_ok"] - cmds0,
                            "state": status["state"]})
    finally:
        stop_boards.set()
        th.join(5.0)
        spy.shutdown()
    assert len(results) == RUNS
    assert sum(r["emcy"] for r in results) == 0, results
    assert sum(r["trips"] for r in results) == 0, results
    assert all(set(r["states"].values()) == {BoardState.STOPPED} for r in results), results
    # every run had operational boards obeying its commands, so their watchdogs were armed when it stopped
    assert all(r["obeyed"] > 0 for r in results), results
