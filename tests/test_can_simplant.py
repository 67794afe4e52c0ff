"""``softarm sim plant``: the boards on wall-clock time, the frame log decoded with cantools and the DBC."""

from __future__ import annotations

import argparse
import itertools
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import can
import cantools
import pytest
from board_driver import drive_boards

from controller.config import Config, config_from_dict
from controller.service.boards_layout import layout_from_config
from drivers.can import BoardLink, NmtCommand, open_bus
from sim.boards.fake_plant import FakePlant
from sim.boards.realtime import run_realtime

ROOT = Path(__file__).resolve().parents[1]
DB = cantools.database.load_file(ROOT / "config" / "softarm.dbc")
_channels = itertools.count()


def _cfg(divider2: bool = True) -> Config:
    valve = [{"node_id": 1, "joint": 0}, {"node_id": 2, "joint": 1, "feedback_divider": 2 if divider2 else 1},
             {"node_id": 3, "joint": 2}]
    return config_from_dict({"bus": {"channel": f"test-can-simplant-{next(_channels)}"},
                             "boards": {"valve": valve}})


def _controller(cfg: Config, seconds: float, started: threading.Event) -> BoardLink:
    """A minimal 500 Hz controller: absolute deadlines, NMT START, then setpoints + SYNC each cycle."""
    bus = open_bus("virtual", cfg.bus.channel, cfg.bus.bitrate)
    link = BoardLink(bus, layout_from_config(cfg))
    started.wait(5.0)
    time.sleep(0.05)
    link.send_nmt(NmtCommand.START)
    drive_boards(link, seconds, 1.0 / cfg.loop.rate_hz)
    bus.shutdown()
    return link


def _run(cfg: Config, log: Path, seconds: float) -> BoardLink:
    started = threading.Event()
    result: dict[str, object] = {}

    def sim() -> None:
        started.set()
        result["summary"] = run_realtime(cfg, duration=seconds + 0.4, log_path=log,
                                         plant_factory=lambda c: FakePlant())

    th = threading.Thread(target=sim)
    th.start()
    link = _controller(cfg, seconds, started)
    th.join(10.0)
    assert "summary" in result
    return link


# plant and controller threads on wall-clock time: a host stall moves the watchdog's 50-60 ms window (62 ms seen
# once in a fresh-clone CI run): a re-run, named in the log, as for the other real-time tests
@pytest.mark.realtime
def test_log_decodes_completely_with_counters_rolling_and_rates_as_configured(tmp_path: Path) -> None:
    cfg = _cfg()
    log = tmp_path / "run.asc"
    link = _run(cfg, log, 1.2)
    c = link.counters
    assert link.all_operational() and c["crc"] + c["counter_repeat"] + c["unexpected_id"] + c["wrong_length"] == 0, c
    assert c["late_reply"] < 0.05 * c["rx_ok"], c  # a reply the board thread sent a cycle late: counted, unused

    frames = list(can.LogReader(str(log)))
    assert len(frames) > 2000
    by_name: dict[str, list[tuple[float, dict]]] = defaultdict(list)
    for f in frames:
        msg = DB.get_message_by_frame_id(f.arbitration_id)  # KeyError = a frame the DBC does not know
        assert f.dlc == msg.length, msg.name
        by_name[msg.name].append((f.timestamp, DB.decode_message(f.arbitration_id, f.data, decode_choices=False)))
    assert set(by_name) >= {"NMT", "SYNC", "VALVE_CMD_1", "VALVE_CMD_2", "VALVE_CMD_3", "PRESSURE_FB_1",
                            "PRESSURE_FB_2", "PRESSURE_FB_3", "ENCODER_FB_10", "HEARTBEAT_1", "HEARTBEAT_10"}
    # the controller stops 0.4 s before the boards: each valve board's watchdog trips once, 50 ms later
    last_cmd = by_name["VALVE_CMD_1"][-1][0]
    for n in (1, 2, 3):
        (t_emcy, emcy), = by_name[f"EMCY_{n}"]
        assert t_emcy > last_cmd and emcy["Error_code"] == 1 and emcy["State"] == 0x10
        assert 50 <= emcy["Detail"] <= 60

    for name, rows in by_name.items():
        if name == "NMT" or name.startswith(("EMCY", "HEARTBEAT")):  # CiA 301 frames without counters
            continue
        key, mod = ("Counter", 256) if name.startswith("VALVE_CMD") else (
            ("SYNC_Counter", 240) if name == "SYNC" else ("Sync_echo", 240))
        steps = {(b[1][key] - a[1][key]) % mod for a, b in itertools.pairwise(rows)}
        # rolling, none repeated, none lost (virtual bus is reliable); board 2 answers every 2nd SYNC
        assert steps == ({2} if name == "PRESSURE_FB_2" else {1}), (name, steps)
    assert all(1 <= row["SYNC_Counter"] <= 240 for _, row in by_name["SYNC"])
    assert {row["NMT_state"] for _, row in by_name["HEARTBEAT_1"]} <= {0, 5, 127}  # CiA 301 states

    started = by_name["NMT"][-1][0]  # the last START (resent if a board booted after the first)

    def count(name: str) -> int:
        return sum(1 for t, _ in by_name[name] if t > started)

    n_sync = count("SYNC")
    # after START the boards answered every SYNC; board 2 every 2nd (feedback_divider = 2)
    assert abs(count("ENCODER_FB_10") - n_sync) <= 1
    assert abs(count("PRESSURE_FB_1") - n_sync) <= 1
    assert abs(count("PRESSURE_FB_2") - n_sync / 2) <= 1
    assert abs(count("VALVE_CMD_3") - n_sync) <= 1
    sync_dt = statistics.median(b[0] - a[0] for a, b in itertools.pairwise(by_name["SYNC"]))
    hb_dt = statistics.median(b[0] - a[0] for a, b in itertools.pairwise(by_name["HEARTBEAT_1"]))
    assert sync_dt == pytest.approx(1.0 / cfg.loop.rate_hz, rel=0.5)
    assert hb_dt == pytest.approx(cfg.boards.heartbeat_period_ms / 1000.0, rel=0.3)
    fb1 = by_name["PRESSURE_FB_1"][-1][1]
    assert fb1["P_ag_meas"] == pytest.approx(2.0, abs=2e-4) and fb1["Safe_pressure"] == 0


@pytest.mark.parametrize("suffix", [".blf", ".log", ".csv"])
def test_other_log_formats_are_readable(tmp_path: Path, suffix: str) -> None:
    cfg = _cfg(divider2=False)
    log = tmp_path / f"run{suffix}"
    _run(cfg, log, 0.3)
    ids = {f.arbitration_id for f in can.LogReader(str(log))}
    assert {0x080, 0x281, 0x18A, 0x201, 0x701} <= ids


def test_cli_rejects_unknown_log_format_and_bad_duration(capsys: pytest.CaptureFixture[str]) -> None:
    from softarm.commands import sim_plant

    ns = argparse.Namespace(config=None, duration=1.0, log="run.txt", verbose=0)
    assert sim_plant.run(ns) == 2
    ns = argparse.Namespace(config=None, duration=-1.0, log=None, verbose=0)
    assert sim_plant.run(ns) == 2
    assert "--duration" in capsys.readouterr().out


@pytest.mark.realtime
def test_cli_runs_the_real_plant_briefly(tmp_path: Path) -> None:
    """`softarm sim plant` end to end with the pymunk plant, in a process of its own as on the robot PC
    (its physics and board threads share that process's GIL, not pytest's), on a udp_hub bus: the boards
    boot, answer a 500 Hz controller, and stop cleanly on SIGTERM."""
    pytest.importorskip("pymunk")
    from drivers.can.udp_hub import CanHub

    with CanHub("127.0.0.1:0") as hub:
        cfg = config_from_dict({"bus": {"interface": "udp_hub", "channel": hub.channel}})
        cfg_file = tmp_path / "cfg.yaml"
        cfg_file.write_text(f"bus:\n  interface: udp_hub\n  channel: '{hub.channel}'\n", encoding="utf-8")
        proc = subprocess.Popen([sys.executable, "-m", "softarm", "sim", "plant", "--config", str(cfg_file),
                                 "--duration", "60", "--log", str(tmp_path / "r.asc")], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            bus = open_bus("udp_hub", hub.channel, cfg.bus.bitrate)
            link = BoardLink(bus, layout_from_config(cfg))
            deadline = time.monotonic() + 30.0  # the plant process imports numpy, pymunk, cantools first
            while not (link.boards and all(b.alive for b in link.boards.values())):
                assert proc.poll() is None and time.monotonic() < deadline, "the boards never sent a heartbeat"
                link.poll(time.monotonic())
                time.sleep(0.01)
            link.send_nmt(NmtCommand.START)
            operational = drive_boards(link, 1.0, 1.0 / cfg.loop.rate_hz)
            bus.shutdown()
        finally:
            if proc.poll() is None:  # SIGTERM, systemd's stop: the CLI's Ctrl-C (stop, flush the log, summary);
                proc.send_signal(signal.SIGTERM)  # not SIGINT, which a shell's background job inherits ignored
            out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert "sim plant:" in out and "frames handled" in out, out
    assert operational
    assert link.encoder is not None
    q = link.encoder.q  # agonist > antagonist on joints 0, 1 and the reverse on joint 2 (board_driver.SETPOINTS)
    assert q[0] > 0.1 and q[1] > 0.1 and q[2] < -0.1 and all(abs(x) < 1.05 for x in q)
    # no bad frame; a reply sent after the next SYNC is counted, not used (late_reply): how many there are
    # depends on the host's load (the plant's physics and boards share one GIL; docs/safety.md "Seen in the
    # demo", benchmarks/demo_runs.py measures it), so only enough on-time replies to drive the arm are asked for
    c = link.counters
    assert all(pr is not None for pr in link.pressure), c
    assert c["crc"] + c["counter_repeat"] + c["unexpected_id"] + c["wrong_length"] == 0, c
    assert c["rx_ok"] >= 100, c
    ids = {f.arbitration_id for f in can.LogReader(str(tmp_path / "r.asc"))}
    assert {0x080, 0x18A, 0x701} <= ids  # SYNC, the encoder's feedback and a heartbeat, in the plant's own log
