"""Worst-case bus load figures and ``softarm check-config`` exit codes and messages."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.config import load_config
from controller.service.boards_layout import layout_from_config
from drivers.can import BoardLayout, ValveBoardSpec, bus_load, frame_bits, max_rate_hz
from softarm.cli import main


def test_frame_bits_worst_case_stuffing() -> None:
    assert frame_bits(8) == 135  # docs/design.md#can-bus
    assert [frame_bits(s) for s in (0, 1, 4, 6)] == [55, 65, 95, 115]
    with pytest.raises(ValueError):
        frame_bits(9)


def test_default_layout_load_at_500_hz_and_1_khz() -> None:
    layout = layout_from_config(load_config())
    at500 = bus_load(layout, 500.0, 1_000_000)
    at1k = bus_load(layout, 1000.0, 1_000_000)
    # per cycle: SYNC 65 + 3 x VALVE_CMD 115 + 3 x PRESSURE_FB 125 + ENCODER_FB 135 = 920 bit;
    # heartbeats: 4 boards x 10 Hz x 95 bit = 3800 bit/s
    assert at500.bits_per_s == 500 * 920 + 3800 == 463_800
    assert at1k.bits_per_s == 1000 * 920 + 3800 == 923_800
    assert at500.load == pytest.approx(0.4638) and at1k.load == pytest.approx(0.9238)
    assert {i.name: i.bits_per_s for i in at500.items} == {
        "SYNC": 32_500, "VALVE_CMD": 172_500, "PRESSURE_FB": 187_500, "ENCODER_FB": 67_500, "HEARTBEAT": 3_800}
    assert max_rate_hz(layout, 1_000_000, 0.75) == pytest.approx((750_000 - 3800) / 920)


def test_feedback_divider_lowers_the_pressure_share() -> None:
    layout = BoardLayout(valve=tuple(ValveBoardSpec(i + 1, i, feedback_divider=2) for i in range(3)))
    assert bus_load(layout, 1000.0, 1_000_000).bits_per_s == 65_000 + 345_000 + 187_500 + 135_000 + 3_800


def _write(tmp_path: Path, text: str) -> str:
    p = tmp_path / "cfg.yaml"
    p.write_text(text, encoding="utf-8")
    return str(p)


def test_check_config_default_is_ok_and_shows_the_load(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-config"]) == 0
    out = capsys.readouterr().out
    assert "46.38%" in out and "463800 bit/s" in out and "valve/pressure node   1 -> joint 0" in out
    assert "encoder node  10" in out and "loop 500 Hz" in out and out.rstrip().endswith("OK")


def test_check_config_positional_file_and_option_agree(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = _write(tmp_path, "loop:\n  rate_hz: 250\n")
    assert main(["check-config", f]) == 0
    a = capsys.readouterr().out
    assert main(["check-config", "--config", f]) == 0
    assert capsys.readouterr().out == a and "loop 250 Hz" in a


def test_check_config_refuses_1khz_with_the_figure_and_the_fixes(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-config", _write(tmp_path, "loop:\n  rate_hz: 1000\n")]) == 2
    out = capsys.readouterr().out
    assert "REFUSED: worst-case CAN bus load 92.4% (923800 bit/s of 1000000 bit/s) at 1000 Hz" in out
    assert "lower loop.rate_hz to <= 811 Hz" in out and "feedback_divider to 2 (73.6%)" in out
    fixed = "loop:\n  rate_hz: 1000\nboards:\n  valve:\n" + "".join(
        f"  - node_id: {n}\n    joint: {n - 1}\n    feedback_divider: 2\n" for n in (1, 2, 3))
    assert main(["check-config", _write(tmp_path, fixed)]) == 0


def test_check_config_suggests_a_higher_bitrate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-config", _write(tmp_path, "bus:\n  bitrate: 500000\n")]) == 2
    assert "raise bus.bitrate to 1000000 (46.4%)" in capsys.readouterr().out


@pytest.mark.parametrize(("text", "expected"), [
    ("boards:\n  feedback_timeout_ms: 5\n  valve:\n  - {node_id: 1, joint: 0, feedback_divider: 4}\n"
     "  - {node_id: 2, joint: 1}\n  - {node_id: 3, joint: 2}\n", "never fresher than boards.feedback_timeout_ms"),
    ("boards:\n  valve:\n  - {node_id: 1, joint: 0, safe_pressure_bar: [5.0, 1.0]}\n"
     "  - {node_id: 2, joint: 1}\n  - {node_id: 3, joint: 2}\n", "safe agonist pressure 5 bar exceeds"),
    ("boards:\n  watchdog_timeout_ms: 4\n", "under 3 loop periods"),
])
def test_check_config_refuses_timing_that_cannot_work(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                      text: str, expected: str) -> None:
    assert main(["check-config", _write(tmp_path, text)]) == 2
    assert expected in capsys.readouterr().out


def test_check_config_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-config", _write(tmp_path, "bus:\n  bitrate: 999\n")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bus.bitrate = 999" in err[0] and "Traceback" not in err[0]
    assert main(["check-config", str(tmp_path / "missing.yaml")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_check_config_notes_node_ids_the_dbc_does_not_list(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-config", _write(tmp_path, "boards:\n  encoder_node_id: 20\n")]) == 0
    assert "differ from config/softarm.dbc" in capsys.readouterr().out


def test_worst_cycle_schedule_staggers_heartbeats_and_phases_dividers() -> None:
    from drivers.can.busload import cycle_schedule

    layout = layout_from_config(load_config())
    s = cycle_schedule(layout, 1000.0, 1_000_000)
    # every cycle: SYNC 65 + 3 x 115 + 3 x 125 + 135 = 920; staggered heartbeats add at most one (95)
    assert s.cyclic_max_bits == 920 and s.worst_bits == 920 + 95 and s.capacity_bits == 1000
    assert not s.fits and s.worst_coincident_bits == 920 + 4 * 95
    # 200 cycles, a heartbeat every 25 ms, each in a cycle of its own (the one at 200 ms is past the window)
    assert set(s.cycle_bits) == {920, 1015} and sum(b > 920 for b in s.cycle_bits) == 7
    div2 = BoardLayout(valve=tuple(ValveBoardSpec(i + 1, i, feedback_divider=2) for i in range(3)))
    s2 = cycle_schedule(div2, 1000.0, 1_000_000)
    # joints 0 and 2 answer on even SYNCs, joint 1 on odd ones: 2 or 1 pressure frames a cycle, never 3
    assert s2.cyclic_max_bits == 65 + 345 + 135 + 2 * 125 and s2.fits
    assert min(s2.cycle_bits) == 65 + 345 + 135 + 125


def test_can_fd_fits_1khz_in_half_the_bus() -> None:
    from drivers.can.busload import cycle_schedule, fd_frame_time_bits, fd_length

    assert [fd_length(n) for n in (0, 8, 9, 13, 33, 64)] == [0, 8, 12, 16, 48, 64]
    with pytest.raises(ValueError):
        fd_length(65)
    # an 8-byte FD frame: 34 nominal bits + 113 data-phase bits at 5 Mbit/s
    assert fd_frame_time_bits(8, 1_000_000, 5_000_000) == pytest.approx(34 + 113 / 5)
    assert fd_frame_time_bits(8, 1_000_000, 1_000_000) > frame_bits(8)  # FD without a faster data phase is longer
    layout = layout_from_config(load_config())
    fd = bus_load(layout, 1000.0, 1_000_000, 5_000_000)
    assert fd.load <= 0.5 and cycle_schedule(layout, 1000.0, 1_000_000, 5_000_000).fits


def test_check_config_prints_the_worst_cycle_and_refuses_one_that_does_not_fit(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-config"]) == 0
    out = capsys.readouterr().out
    assert "worst cycle: 1015 of 2000 bit per 2 ms (50.7%" in out and "every heartbeat in one cycle: 1300 bit" in out
    assert "as CAN FD" in out
    # 1 kHz at a 95 % budget: the average (92.4 %) passes, the worst cycle (1015 of 1000 bit) does not
    assert main(["check-config", _write(tmp_path, "loop:\n  rate_hz: 1000\nbus:\n  load_budget: 0.95\n")]) == 2
    assert "REFUSED: the worst control cycle carries 1015 bit, one 1 ms period holds 1000" in capsys.readouterr().out
    assert main(["check-config", _write(tmp_path, "loop:\n  rate_hz: 1000\nbus:\n  fd: true\n")]) == 0
    out = capsys.readouterr().out
    assert "CAN FD frames with bit-rate switch to 5 Mbit/s" in out and "44.70% of 1000.0 kbit/s" in out


def test_the_controller_refuses_a_rate_its_bus_cannot_carry(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """The service applies check-config's bus rule itself (``--rate`` included), before it opens anything: at
    1 kHz with pressure feedback on every SYNC the lowest-priority board's frames starve and its watchdog
    trips, which is what an unchecked 1 kHz run did."""
    f = _write(tmp_path, "bus:\n  interface: virtual\n  channel: refuse-test\n")
    assert main(["controller", "--config", f, "--rate", "1000", "--duration", "1"]) == 2
    out = capsys.readouterr().out
    assert "refusing to start" in out and "feedback_divider to 2" in out


def test_bench_loop_gives_1khz_a_bus_that_carries_it(tmp_path: Path) -> None:
    from controller.config import load_config
    from softarm.commands.bench_loop import fit_bus
    from softarm.commands.check_config import bus_problems

    assert fit_bus("", 500.0) == ("", 1)
    boards, d = fit_bus("", 1000.0)
    assert d == 2 and boards.lstrip().startswith("boards:")
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text(boards)
    cfg = load_config(cfg_file)
    assert not bus_problems(cfg, 1000.0) and bus_problems(load_config(), 1000.0)
    assert {v.feedback_divider for v in cfg.boards.valve} == {2}
