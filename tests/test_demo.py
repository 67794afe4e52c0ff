"""``softarm demo`` end to end (not paced, to keep the suite fast): files, fields, telemetry received."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from softarm.cli import main


def test_demo_writes_summary_report_and_plots(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--mode", "lockstep", "--out", str(out), "--fast"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert len(s["targets"]) == 5 and s["all_reached"]
    for t in s["targets"]:
        assert set(t) >= {"q_target", "reached", "final_error_rad", "overshoot_pct", "settling_time_s"}
        assert t["reached"] and t["final_error_rad"] < 0.02
    lp = s["loop"]
    assert lp["rate_hz"] == 500.0
    assert set(lp["lateness_us"]) == {"p50", "p99", "p999", "max"}
    assert set(lp["compute_us"]) >= {"p50", "p99"} and "overruns" in lp
    tel = s["telemetry"]
    assert tel["received_state"] > 0 and tel["undecodable"] == 0
    assert tel["published"] >= tel["received_state"]
    refused = [c for c in s["commands"] if c["reply"].get("ok") is False]
    assert refused and "joint limit" in refused[0]["reply"]["reason"]
    for png in ("joints.png", "pressures.png", "stiffness.png", "loop_timing.png"):
        assert (out / png).stat().st_size > 10_000
    report = (out / "report.md").read_text()
    assert "| 5 |" in report and "joints.png" in report


def test_demo_duration_budget_skips_targets(tmp_path: Path) -> None:
    out = tmp_path / "short"
    assert main(["demo", "--mode", "lockstep", "--out", str(out), "--fast", "--duration", "3"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert 1 <= len(s["targets"]) < 5


def test_camera_kill_needs_the_realtime_demo(tmp_path: Path, capsys: Any) -> None:
    assert main(["demo", "--mode", "lockstep", "--camera-kill", "1", "--out", str(tmp_path)]) == 2
    assert main(["demo", "--camera-kill", "-1", "--out", str(tmp_path)]) == 2
    assert "--camera-kill" in capsys.readouterr().out
