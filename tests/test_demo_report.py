"""The real-time demo's report.md and plots, from a synthetic run: written for people (issue 17)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from controller.config import load_config
from sim.demo.report import _err, write_realtime_report


def _summary(rt: dict[str, Any], iso: dict[str, Any]) -> dict[str, Any]:
    return {
        "mode": "realtime/hub", "mode_reason": "test", "wall_time_s": 21.234,
        "processes": {"controller": {"pid": 1, "exit_code": 0}},
        "targets": [{"q_target": [0.1, 0.2, 0.3], "note": "n", "stiffness_policy": "cf_vst", "reached": True,
                     "final_error_rad": 0.0, "overshoot_pct": 2.345, "settling_time_s": 3.2619}],
        "loop": {"rate_hz": 500.0, "cycles": 10000, "lateness_us": {"p50": 3.0, "p99": 120.0, "p999": 900.0,
                                                                     "max": 64800.0}, "overruns": 3, "rt": rt},
        "hand": {"scenario": "slow hand", "speed_mps": 0.5, "region": "hand", "camera_rate_hz": 30.0,
                 "camera_latency_ms": 60.0, "perception_grid": 32, "physics_rate_hz": 1000.0,
                 "feedback_timeout_ms": 100.0, "watchdog_timeout_ms": 100.0, "min_clearance_m": 0.14,
                 "min_estimated_distance_m": 0.08, "contact": bool(iso), "peak_force_n": 0.0, "iso": iso,
                 "within_iso": True, "camera_frames_processed": 393.0, "max_f_r_nm": [1.5, 0.5, 0.0],
                 "min_stiffness_pct": 31.0},
        "telemetry": {"received_state": 600, "received_loop": 20, "received_truth": 2000, "received_pictures": 40,
                      "time_offset_s": 266.58},
        "commands": [{"op": "move", "payload": {"q": [0.1, 0.2, 0.3], "id": "demo-1"}, "reply": {"ok": True}}],
        "director": {}, "supervisor": {"final_state": "ready", "reason": "done"},
        "host": {"cpus": 2, "load_avg_1_5_15_at_end": [3.5, 2.0, 1.0], "encoder_resolution_rad": 2 * np.pi / 65536},
    }


def test_report_reads_like_a_report(tmp_path: Path) -> None:
    path = tmp_path / "report.md"
    write_realtime_report(path, _summary({"sched_fifo": False, "memory_locked": False, "gc_frozen": True,
                                          "warnings": ["SCHED_FIFO refused (EPERM)"]}, {}), [])
    text = path.read_text()
    assert text.index("## What this run shows") < text.index("## Processes")
    assert "kept at least 14.0 cm" in text and "1 of 1 targets were reached" in text
    assert "**no SCHED_FIFO**" in text and "**memory not locked**" in text and "3.5 / 2 / 1" in text
    assert "frames processed by the controller: 393\n" in text  # an integer, not 393.0
    assert "0 (within the encoder's" in text and "0.0000" not in text
    assert "no contact, so no force to check" in text
    assert "64.8 ms" in text and "every 10th cycle" in text  # the max, and why the plot's peak is lower
    assert "266.58 s" in text and "minus" not in text  # the clock offset explained, not "controller minus..."
    self_filter, commands = text.index("## Self-filter timing"), text.index("## Commands sent")
    assert self_filter < commands < text.index("`cmd/move`")  # the command list has its own heading


def test_report_with_rt_and_contact(tmp_path: Path) -> None:
    iso = {"hand": {"transient_peak_n": 120.4, "transient_limit_n": 280.0, "quasi_static_peak_n": 40.0,
                    "quasi_static_limit_n": 140.0, "within_limits": True}}
    path = tmp_path / "report.md"
    s = _summary({"sched_fifo": True, "priority": 80, "memory_locked": True, "gc_frozen": True}, iso)
    s["hand"]["peak_force_n"] = 120.4
    write_realtime_report(path, s, ["hand_timeline.png"])
    text = path.read_text()
    assert "SCHED_FIFO priority 80, memory locked (mlockall)" in text and "within the ISO/TS 15066" in text
    assert "transient 120/280 N" in text and "![hand_timeline.png](hand_timeline.png)" in text


def test_a_fault_is_said_up_front(tmp_path: Path) -> None:
    s = _summary({}, {})
    s["supervisor"] = {"final_state": "fault", "reason": "encoder feedback stale (100.0 ms)"}
    s["flight_dumps"] = ["flight-1.json"]
    write_realtime_report(tmp_path / "r.md", s, [])
    head = (tmp_path / "r.md").read_text().split("## Processes")[0]
    assert "ended in FAULT (encoder feedback stale" in head and "1 dump(s) to flight/" in head
    assert "real-time set-up not reported" in head


def test_final_error_formatting() -> None:
    res = 2 * np.pi / 65536
    assert _err(None, res) == "-" and _err(0.0, res).startswith("0 (within")
    assert _err(0.0123, res) == "12.3 mrad" and _err(0.25, res) == "0.250 rad"


def test_plots_from_telemetry_with_and_without_new_fields(tmp_path: Path) -> None:
    from sim.demo.node import scenario
    from sim.demo.plots import write_realtime_plots

    cfg = load_config()
    t = np.linspace(0.0, 10.0, 200)
    states: list[dict[str, Any]] = []
    for i, ti in enumerate(t):
        d: dict[str, Any] = {"t": ti, "q": [0.1 * np.sin(ti), 0.2, 0.1], "q_ref": [0.1, 0.2, 0.1],
                             "f_r": [0.0, 0.1, 0.0], "stiffness_pct": [100.0, 80.0, 60.0], "min_distance_m": 0.08,
                             "lateness_us": 5.0 + i}
        if i % 2:  # half the samples from a controller that also tracks bodies
            d.update(separation_m=0.3, approach_mps=0.1)
        states.append(d)
    truth = [{"t": ti, "q": [0.1, 0.2, 0.1], "clearance_m": 0.8 - 0.05 * ti, "force_peak_n": {"hand": 0.0},
              "bodies": [{"kind": "circle", "pos": [0.7 - 0.02 * ti, 0.48], "radius": 0.045, "angle": 0.0,
                          "half_length": 0.0},
                         {"kind": "capsule", "pos": [0.85, 0.48], "radius": 0.04, "angle": 3.14, "half_length": 0.12}]}
             for ti in t]
    forces = {"hand": (t, np.zeros_like(t))}
    summary = {"mode": "realtime/hub", "targets": [{"t_cmd_s": 1.0}],
               "loop": {"lateness_us": {"p99": 120.0, "max": 64800.0}}}
    names = write_realtime_plots(tmp_path, cfg, scenario(), states, t, truth, forces, summary)
    assert names == ["hand_timeline.png", "hand_workspace.png"]
    for n in names:
        assert (tmp_path / n).stat().st_size > 20_000


def test_contact_summary_counts_false_detections_and_the_pin_sequence(tmp_path: Path) -> None:
    """Detections are checked against the plant's truth (a touch within 0.1 s); the delay from the first touch,
    the release and the resume are on the scenario clock; report.md and contact_timeline.png show them."""
    from sim.demo.node import scenario
    from sim.demo.plots import write_realtime_plots
    from sim.demo.report import contact_summary

    offset = 100.0
    status = {"safety": {"contact_detection": True, "reaction": ["retract", "hold"],
                         "residual": {"samples": 5000, "max_nm": [5.0, 1.0, 0.1], "p99_nm": [1.0, 0.4, 0.05],
                                      "threshold_nm": [4.5, 1.8, 0.3]},
                         "events": [{"t": offset + 2.006, "link": 3, "joint": 2, "residual_nm": [5.0, 2.0, 0.2],
                                     "reaction": "retract"},
                                    {"t": offset + 4.0, "link": 1, "joint": 1, "residual_nm": [5.0, 0.0, 0.0],
                                     "reaction": "retract"},
                                    {"t": offset + 6.0, "resumed": "clear"}]}}
    tt = np.arange(0.0, 10.0, 0.01)
    truth = [{"t": float(x), "force_peak_n": {"hand": 30.0 if 2.0 <= x < 2.05 else 0.0}} for x in tt]
    t = np.arange(0.0, 10.0, 0.02)
    st = [{"t": float(x), "reaction": "retract" if 2.0 <= x < 2.3 else ("hold" if 2.3 <= x < 6.0 else None),
           "residual_nm": [0.1, 0.05, 0.01],
           "contact_threshold_nm": [9.0, 1.8, 0.3] if 1.0 <= x < 1.5 else [4.5, 1.8, 0.3]} for x in t]
    c = contact_summary(status, t, st, offset, offset, truth)
    assert c["detections"] == 2 and c["false_detections"] == 1
    assert c["first_touch_s"] == 2.0 and c["detection_delay_ms"] == 6.0
    assert c["released_s"] == 2.05 and c["resumed_s"] == 6.0 and c["reactions_seen"] == ["hold", "retract"]
    s = _summary({}, {"hand": {"transient_peak_n": 30.0, "transient_limit_n": 280.0, "quasi_static_peak_n": 0.0,
                               "quasi_static_limit_n": 140.0, "within_limits": True}})
    s.update(scene="pin", contact_detection=c)
    s["targets"][0]["t_cmd_s"] = 1.3
    write_realtime_report(tmp_path / "r.md", s, [])
    text = (tmp_path / "r.md").read_text()
    assert "## Contact detection" in text and "Pinning scene" in text and "6.0 ms later" in text
    assert "a false detection" in text and "resumed (clear)" in text
    cfg = load_config()
    states = [{**d, "q": [0.1, 0.2, 0.1], "q_ref": [0.1, 0.2, 0.1], "f_r": [0.0, 0.0, 0.0],
               "stiffness_pct": [30.0, 30.0, 30.0], "lateness_us": 5.0} for d in st]
    truth_full = [{**d, "q": [0.1, 0.2, 0.1], "clearance_m": 0.1, "bodies": []} for d in truth]
    names = write_realtime_plots(tmp_path, cfg, scenario("pin"), states, t, truth_full,
                                 {"hand": (tt, np.array([d["force_peak_n"]["hand"] for d in truth]))}, s)
    assert "contact_timeline.png" in names and (tmp_path / "contact_timeline.png").stat().st_size > 20_000


def test_vision_losses_are_explained_and_a_starved_perception_named(tmp_path: Path) -> None:
    s = _summary({}, {})
    write_realtime_report(tmp_path / "ok.md", s, [])
    assert "Vision was lost" not in (tmp_path / "ok.md").read_text()  # no losses: nothing said
    s["targets"][0]["reached"] = False
    s["hand"]["vision"] = {"lost_count": 7, "frames_received": 400.0, "frames_processed": 180.0,
                           "cpu_frame_ms_p50": 6.5, "update_ms_p50": 64.0, "e2e_ms_p50": 190.0}
    write_realtime_report(tmp_path / "r.md", s, [])
    text = (tmp_path / "r.md").read_text()
    head = text.split("## Processes")[0]
    assert "0 of 1 targets were reached" in head and "Vision was lost 7 time(s)" in head
    assert "vision lost 7 time(s)" in text and "6.5 ms of CPU per frame but took 64 ms" in text
    assert "2 CPUs, load 3.5" in text
    s["hand"]["vision"]["update_ms_p50"] = 9.0  # not waiting for a core: no claim that it did
    write_realtime_report(tmp_path / "r2.md", s, [])
    assert "waited for a core" not in (tmp_path / "r2.md").read_text()


def test_lateness_legend_shows_microseconds_below_a_tenth_of_a_millisecond() -> None:
    """A p99 lateness of 2.8 µs read "0.00 ms" in the demo's timeline legend."""
    from sim.demo.plots import _ms_label

    assert _ms_label(0.0028) == "2.8 µs" and _ms_label(1.73) == "1.73 ms" and _ms_label(0.1) == "0.10 ms"
