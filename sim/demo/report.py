"""The real-time demo's report: summary.json, report.md and PNGs from what the monitor recorded.

Time axis: the scenario clock of the plant's truth channel (0 = the hand starts). Controller telemetry is
stamped on CLOCK_MONOTONIC, the clock the scenario start ``t0_mono`` is taken on, so it lines up exactly.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from controller.config import Config
from sim.demo.monitor_log import load_jsonl, series


def _align(director: dict[str, Any]) -> float | None:
    """Controller t minus scenario t: the controller's clock is CLOCK_MONOTONIC (controller.service.clock.WallClock),
    as is the director's and the plant's on one host (a network namespace shares it), so it is ``t0_mono``."""
    t0 = director.get("t0_mono")
    return None if t0 is None else float(t0)


def build_report(out: Path, cfg: Config, *, mode: str, why: str, rcs: dict[str, int | None], pids: dict[str, int],
                 director_rc: int | None, wall_s: float, camera_killed_mono: float | None = None,
                 scene: str = "avoid") -> dict[str, Any]:
    from sim.demo.node import scenario, timeline
    from sim.experiments.hand_scenario import iso_check
    from sim.runners.lockstep import evaluate_segment

    sc = scenario(scene)
    end_at = timeline(scene)[1]
    logs = out / "logs"
    docs = load_jsonl(out / "telemetry.jsonl")
    k = cfg.zenoh.robot
    states = [d for d in docs if d.get("key") == f"softarm/{k}/telemetry/state"]
    loops = [d for d in docs if d.get("key") == f"softarm/{k}/telemetry/loop"]
    truth = [d for d in docs if d.get("key") == f"softarm/{k}/telemetry/sim_truth" and d.get("t", -1) >= 0]
    pictures = sum(1 for d in docs if d.get("key", "").endswith("perception/occupancy"))
    director = _read(logs / "director.json")
    status = _read(logs / "controller-status.json")
    offset = _align(director)
    st = [d for d in states if offset is not None and d.get("q") and None not in d["q"]]
    t = np.array([d["t"] for d in st]) - (offset or 0.0)
    q = series(st, "q") if st else np.zeros((0, 3))
    t0 = float(director.get("t0_mono") or 0.0)
    moves = [c for c in director.get("commands", []) if c["payload"].get("id") in ("demo-1", "demo-2")]
    targets = []
    for i, c in enumerate(moves):
        t_cmd = float(c["t_mono"]) - t0
        t_stop = float(moves[i + 1]["t_mono"]) - t0 if i + 1 < len(moves) else end_at
        sel = (t >= t_cmd) & (t <= t_stop)
        if np.count_nonzero(sel) < 2 or not c["reply"].get("ok"):
            targets.append({"q_target": c["payload"]["q"], "reached": False, "final_error_rad": None,
                            "overshoot_pct": None, "settling_time_s": None, "t_cmd_s": round(t_cmd, 3),
                            "stiffness_policy": None, "accepted": bool(c["reply"].get("ok")),
                            "note": f"not run: {c['reply'].get('reason') or 'no telemetry'} (controller "
                                    f"{c['reply'].get('state')})"})
            continue
        q_start = q[np.flatnonzero(sel)[0]]
        r = evaluate_segment(t[sel], q[sel], q_start, np.asarray(c["payload"]["q"]), cfg.control.target_tolerance_rad,
                             t_cmd)
        targets.append({**r.as_dict(), "stiffness_policy": st[int(np.flatnonzero(sel)[-1])]["policy"],
                        "accepted": bool(c["reply"].get("ok")),
                        "note": "hand in the way when commanded" if c["payload"]["id"] == "demo-1" else
                                "hand gone"})
    tt = np.array([d["t"] for d in truth])
    clear = np.array([d["clearance_m"] for d in truth])
    forces: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for region in {r for d in truth for r in d["force_peak_n"]}:
        forces[region] = (tt, np.array([d["force_peak_n"].get(region, 0.0) for d in truth]))
    peak = max((float(f.max()) for _t, f in forces.values() if f.size), default=0.0)
    iso = iso_check(forces)
    load_end = _loadavg()
    est = [d["min_distance_m"] for d in st if d.get("min_distance_m") is not None]
    vis = status.get("vision", {}) if status else {}
    per = vis.get("perception", {}) if isinstance(vis, dict) else {}
    lp = status.get("loop", {}) if status else {}
    summary: dict[str, Any] = {
        "mode": f"realtime/{mode}",
        "scene": scene,
        "mode_reason": why,
        "processes": {n: {"pid": pids.get(n), "exit_code": rc} for n, rc in rcs.items()},
        "targets": targets,
        "all_reached": bool(targets) and len(targets) == 2 and all(x["reached"] for x in targets),
        "loop": {"rate_hz": lp.get("rate_hz"), "lateness_us": lp.get("lateness_us"), "overruns": lp.get("overruns"),
                 "missed_periods": lp.get("missed_periods"), "compute_us": lp.get("compute_us"),
                 "cycles": lp.get("cycles"), "rt": status.get("rt") if status else None},
        "hand": {
            "scenario": "Fig. 12 slow hand: 0.5 m/s into the arm's path, dwell 2 s, leaves" if scene == "avoid" else
                        "pinning: the slow hand stands in the arm's path for 3 s with the C-Force off; the arm "
                        "drives into it",
            "speed_mps": sc.speed_mps, "region": sc.region,
            "camera_rate_hz": cfg.camera.rate_hz, "camera_latency_ms": cfg.camera.latency_ms,
            "perception_grid": cfg.perception.grid, "physics_rate_hz": cfg.plant.physics_rate_hz,
            "feedback_timeout_ms": cfg.boards.feedback_timeout_ms,
            "watchdog_timeout_ms": cfg.boards.watchdog_timeout_ms,
            "min_clearance_m": float(clear.min()) if clear.size else None,
            "min_estimated_distance_m": float(min(est)) if est else None,
            "contact": bool(peak > 1.0), "peak_force_n": peak, "iso": iso,
            # no contact: nothing to compare with the limits; said so instead of an empty "iso" beside "true"
            "within_iso": all(v["within_limits"] for v in iso.values()),
            "iso_note": "no contact, so no force to check" if not iso else "checked per touched region",
            "camera_frames_processed": per.get("frames_processed"),
            "vision": vision_summary(vis, per),
            "max_f_r_nm": [float(x) for x in np.nanmax(np.abs(series(st, "f_r")), axis=0)] if st else None,
            "min_stiffness_pct": float(np.nanmin(series(st, "stiffness_pct"))) if st else None,
        },
        "contact_detection": contact_summary(status, t, st, offset, t0, truth),
        "telemetry": {"received_state": len(states), "received_loop": len(loops), "received_truth": len(truth),
                      "received_pictures": pictures, "time_offset_s": offset},
        "commands": director.get("commands", []),
        "director": {"exit_code": director_rc, "ok": director.get("ok", False), "error": director.get("error")},
        "supervisor": {"final_state": status.get("state") if status else None,
                       "reason": status.get("reason") if status else None},
        "wall_time_s": round(wall_s, 2),
        "flight_dumps": sorted(p.name for p in (out / "flight").glob("*.json")) if (out / "flight").is_dir() else [],
        "host": {"cpus": os.cpu_count(), "load_avg_1_5_15_at_end": load_end,
                 "encoder_resolution_rad": 2 * math.pi / cfg.plant.encoder_counts_per_rev},
    }
    if camera_killed_mono is not None:
        summary["camera_kill"] = camera_kill_summary(st, t, camera_killed_mono - (offset or 0.0))
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    from sim.demo.plots import write_realtime_plots

    plots = write_realtime_plots(out, cfg, sc, st, t, truth, forces, summary) if st and truth else []
    write_realtime_report(out / "report.md", summary, plots)
    return summary


def contact_summary(status: dict[str, Any], t: np.ndarray, st: list[dict[str, Any]], offset: float | None,
                    t0: float, truth: list[dict[str, Any]]) -> dict[str, Any]:
    """The contact observer in this run, from the controller's final status (every loop-rate sample: the
    residual's maximum and p99 per joint, the detections and resumes) and its telemetry (the reactions seen).
    Event times are on the controller's clock; here they are scenario time. A detection with no touch in the
    plant's truth (force > 1 N within 0.1 s) is a false detection."""
    saf = status.get("safety") or {}
    events = []
    touch_t = [float(d["t"]) for d in truth if max(d.get("force_peak_n", {}).values(), default=0.0) > 1.0]
    for e in saf.get("events") or []:
        e = dict(e)
        if e.get("t") is not None and offset is not None:
            e["t"] = round(float(e["t"]) - offset, 4)
        if "link" in e:
            e["touch"] = any(abs(tt - e["t"]) <= 0.1 for tt in touch_t) if e.get("t") is not None else None
        events.append(e)
    detections = [e for e in events if "link" in e]
    reactions = sorted({str(d["reaction"]) for d in st if d.get("reaction")})
    first_touch = touch_t[0] if touch_t else None
    first_det = next((float(e["t"]) for e in detections if e.get("t") is not None), None)
    released = resumed = None
    if first_det is not None:
        # released: the first truth sample after the detection with no force on any body
        released = next((float(d["t"]) for d in truth if float(d["t"]) > first_det and
                         max(d.get("force_peak_n", {}).values(), default=0.0) <= 1.0), None)
        resumed = next((float(e["t"]) for e in events if "resumed" in e and e.get("t") is not None and
                        float(e["t"]) > first_det), None)
    return {"enabled": bool(saf.get("contact_detection")), "reaction": saf.get("reaction"),
            "events": events, "detections": len(detections),
            "false_detections": sum(1 for e in detections if e.get("touch") is False),
            "residual": saf.get("residual"), "reactions_seen": reactions,
            "first_touch_s": first_touch, "first_detection_s": first_det,
            "detection_delay_ms": None if first_touch is None or first_det is None else
            round((first_det - first_touch) * 1e3, 1),
            "released_s": released, "resumed_s": resumed}


def camera_kill_summary(st: list[dict[str, Any]], t: np.ndarray, t_kill: float) -> dict[str, Any]:
    """What the controller's vision-lost fallback did after the camera was killed at ``t_kill`` (scenario s),
    from its telemetry: when vision was lost, the fallback modes and hold reasons seen, the growth."""
    after = [(float(ti), d) for ti, d in zip(t.tolist(), st, strict=True) if ti >= t_kill]
    lost = next((ti for ti, d in after if d.get("vision_stale")), None)
    growth = [d["fallback_growth_m"] for _ti, d in after if d.get("fallback_growth_m") is not None]
    pct = [max(d["stiffness_pct"]) for _ti, d in after if d.get("vision_stale") and d.get("stiffness_pct")
           and None not in d["stiffness_pct"] and d.get("state", "running") == "running"]  # (not the safe P_t)
    return {"killed_at_s": round(t_kill, 3), "vision_lost_at_s": None if lost is None else round(lost, 3),
            "detect_s": None if lost is None else round(lost - t_kill, 3),
            "fallback_modes": sorted({d["fallback"] for _ti, d in after if d.get("fallback")}),
            "hold_reasons": sorted({d["hold"] for _ti, d in after if d.get("hold")}),
            "max_growth_m": max(growth) if growth else None,
            "max_stiffness_pct_while_lost": max(pct) if pct else None}


def _read(path: Path) -> dict[str, Any]:
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, ValueError):
        return {}


def vision_summary(vis: dict[str, Any], per: dict[str, Any]) -> dict[str, Any]:
    """How often vision was lost and why it could be: frames in and mapped, and a frame's CPU against its wall
    time (a frame that takes many times its CPU waited for a core: the host is short of CPU)."""
    return {"lost_count": vis.get("lost_count"), "frames_received": per.get("frames_received"),
            "frames_processed": per.get("frames_processed"), "cpu_frame_ms_p50": per.get("cpu_frame_ms_p50"),
            "update_ms_p50": per.get("update_ms_p50"), "e2e_ms_p50": per.get("e2e_ms_p50"),
            "process_nice": per.get("process_nice")}


def _vision_lines(v: dict[str, Any], cpus: int | None, load: list[float] | None) -> list[str]:
    n = v.get("lost_count")
    if not n:
        return []
    out = [f"- vision lost {n} time(s) during the run (no frame mapped within `perception.stale_after_ms`): each "
           "time the arm made a protective stop until frames came back, as the vision-lost fallback must "
           "(docs/supervisor.md), which costs the task time"]
    cpu, wall = v.get("cpu_frame_ms_p50"), v.get("update_ms_p50")
    if cpu and wall and wall > 2.0 * cpu:
        out.append(f"- perception needed {cpu:.1f} ms of CPU per frame but took {wall:.0f} ms of wall time (p50): "
                   f"it waited for a core. The host ({cpus} CPUs, load {load[0] if load else '?'} at the end) is "
                   "short of CPU for the real-time simulation plus perception; on the robot PC the boards and the "
                   "camera are hardware (docs/control.md \"The demo at the boards' own timeouts\")")
    return out


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _err(x: float | None, res: float) -> str:
    """A final error for people: an exact 0 is the encoder reading the target, said so, not '0.0000'."""
    if x is None:
        return "-"
    if x < 0.5 * res:
        return f"0 (within the encoder's {res * 1e3:.2f} mrad step)"
    return f"{x * 1e3:.1f} mrad" if x < 0.1 else f"{x:.3f} rad"


def _int(x: Any) -> str:
    return "-" if x is None else f"{int(round(float(x))):d}"


def _rt_line(rt: Any, host: dict[str, Any]) -> str:
    """The run's real-time conditions: SCHED_FIFO, mlockall, gc.freeze and the host's load."""
    if not isinstance(rt, dict) or not rt:
        conditions = "real-time set-up not reported by the controller"
    else:
        fifo = (f"SCHED_FIFO priority {rt.get('priority')}" if rt.get("sched_fifo") else
                "**no SCHED_FIFO** (not permitted here: the loop ran at normal priority)")
        mem = "memory locked (mlockall)" if rt.get("memory_locked") else "**memory not locked** (mlockall refused)"
        gc = "gc frozen" if rt.get("gc_frozen") else "gc not frozen"
        conditions = f"{fifo}, {mem}, {gc}"
        if rt.get("warnings"):
            conditions += " — " + "; ".join(str(w) for w in rt["warnings"])
    load = host.get("load_avg_1_5_15_at_end")
    load_s = (f"host load average {load[0]:g} / {load[1]:g} / {load[2]:g} (1 / 5 / 15 min) on {host.get('cpus')} "
              "CPUs at the end" if load else "host load unknown")
    return f"Real-time conditions: {conditions}; {load_s}; no PREEMPT_RT kernel assumed."


def _shows(s: dict[str, Any]) -> str:
    """The "what this run shows" paragraph."""
    h, targets = s["hand"], s["targets"]
    reached = sum(1 for x in targets if x["reached"])
    parts = [f"A simulated hand moved at {h['speed_mps']:g} m/s into the arm's path while the arm was commanded "
             f"through {len(targets)} targets; the controller knew of the hand only through the simulated depth "
             f"camera. {reached} of {len(targets)} targets were reached."]
    lost = (h.get("vision") or {}).get("lost_count")
    if lost and reached < len(targets):
        parts.append(f"Vision was lost {lost} time(s) and the arm stopped each time (\"The hand\" below says why).")
    if h["min_clearance_m"] is not None:
        parts.append(f"The arm kept at least {_cm(h['min_clearance_m'])} from the hand and forearm"
                     + (", without touching them." if not h["contact"] else
                        f"; it touched them with a peak force of {h['peak_force_n']:.0f} N, "
                        + ("within" if h["within_iso"] else "ABOVE") + " the ISO/TS 15066 limits."))
    else:
        parts.append("No plant truth was recorded, so the clearance is unknown.")
    c = s.get("contact_detection") or {}
    if s.get("scene") == "pin":
        parts.append("Pinning scene: the C-Force was off, so the arm drove into the hand standing in its path.")
        if c.get("first_detection_s") is not None:
            parts.append(f"First touch at t = {_n(c.get('first_touch_s'), '.2f')} s; the momentum observer detected "
                         f"the contact {_n(c.get('detection_delay_ms'), '.1f')} ms later; the reaction "
                         f"({' → '.join(c.get('reactions_seen') or []) or 'none'}) let the hand go"
                         + (f" (no force from t = {c['released_s']:.2f} s)" if c.get("released_s") is not None
                            else "") + "; the task resumed "
                         + (f"at t = {c['resumed_s']:.2f} s" if c.get("resumed_s") is not None else
                            "**not** (no resume event)") + ".")
        else:
            parts.append("**No contact was detected.**")
    sup = s.get("supervisor") or {}
    if sup.get("final_state") == "fault":
        dumps = s.get("flight_dumps") or []
        parts.append(f"The controller ended in FAULT ({sup.get('reason')})"
                     + (f"; the flight recorder wrote {len(dumps)} dump(s) to flight/ in this directory." if dumps
                        else ".") + " See the real-time conditions below: a loaded host can stall the loop.")
    if h.get("max_f_r_nm") and h.get("min_stiffness_pct") is not None:
        parts.append(f"The repulsive C-Force reached {max(h['max_f_r_nm']):.2f} Nm and CF-VST softened the joints "
                     f"to {h['min_stiffness_pct']:.0f} % of MAX while the hand was near.")
    return " ".join(parts)


def write_realtime_report(path: Path, s: dict[str, Any], plots: list[str]) -> None:
    h, lp = s["hand"], s["loop"]
    host = s.get("host", {})
    res = float(host.get("encoder_resolution_rad") or 2 * math.pi / 65536)
    lines = ["# softarm demo (real time, across processes)", "",
             "## What this run shows", "", _shows(s), "",
             f"Mode: **{s['mode']}** — {s['mode_reason']}. Wall time {s['wall_time_s']:.1f} s. "
             + _rt_line(lp.get("rt"), host), "",
             "## Processes", "", "| process | pid | exit code |", "|---|---|---|"]
    lines += [f"| {n} | {p['pid']} | {p['exit_code']} |" for n, p in s["processes"].items()]
    lines += ["", "## Targets", "",
              "| # | q_target (rad) | note | stiffness | reached | final error | overshoot (%) | settling (s) |",
              "|---|---|---|---|---|---|---|---|"]
    for i, x in enumerate(s["targets"]):
        lines.append(f"| {i + 1} | {x['q_target']} | {x['note']} | {x['stiffness_policy'] or '-'} | "
                     f"{'yes' if x['reached'] else 'NO'} | {_err(x['final_error_rad'], res)} | "
                     f"{_n(x['overshoot_pct'], '.1f')} | {_n(x['settling_time_s'], '.2f')} |")
    if not s["targets"]:
        lines.append(f"| - | no target evaluated (director: {s['director']}) | | | | | | |")
    lines += ["", "Final error: the largest joint's |q − q_target| at the end of the segment, from the encoder "
              f"(resolution {res * 1e3:.3f} mrad, so a reading on the target is exactly 0)."]
    iso = "; ".join(f"{r}: transient {v['transient_peak_n']:.0f}/{v['transient_limit_n']:.0f} N, quasi-static "
                    f"{v['quasi_static_peak_n']:.0f}/{v['quasi_static_limit_n']:.0f} N" for r, v in h["iso"].items())
    max_fr = ", ".join(f"{x:.2f}" for x in h["max_f_r_nm"]) if h.get("max_f_r_nm") else "-"
    lines += ["", "## The hand", "", h["scenario"] + f". Camera {h['camera_rate_hz']:g} Hz, "
              f"{h['camera_latency_ms']:g} ms latency; perception grid {h['perception_grid']}^3; physics "
              f"{h['physics_rate_hz']:g} Hz; feedback timeout {h['feedback_timeout_ms']:g} ms, board watchdog "
              f"{h['watchdog_timeout_ms']:g} ms (relaxed for a PC without a real-time kernel; defaults 20 / 50 ms). ",
              "",
              f"- true minimum clearance arm–hand/forearm: {_cm(h['min_clearance_m'])}; nearest obstacle point the "
              f"camera-fed C-obstacle reported: {_cm(h['min_estimated_distance_m'])} (the table under the arm "
              "counts too, so this is not the distance to the hand)",
              f"- contact: {'YES' if h['contact'] else 'no'}; peak contact force {h['peak_force_n']:.1f} N",
              f"- ISO/TS 15066 ({h['region']}): "
              + (f"{'within limits' if h['within_iso'] else 'EXCEEDED'} ({iso})" if iso else
                 "no contact, so no force to check against the limits (hand 280 N transient, 140 N quasi-static)"),
              f"- largest |F_R| per joint: {max_fr} Nm; lowest stiffness "
              f"{_n(h['min_stiffness_pct'], '.0f')} % of MAX (CF-VST)",
              f"- camera frames processed by the controller: {_int(h['camera_frames_processed'])}",
              *_vision_lines(h.get("vision") or {}, (s.get("host") or {}).get("cpus"),
                            (s.get("host") or {}).get("load_avg_1_5_15_at_end")), "",
              "## Contact detection", "", _contact_lines(s.get("contact_detection") or {}), "",
              "## Loop", ""]
    lat = lp.get("lateness_us") or {}
    lines += [f"{_n(lp.get('rate_hz'), 'g')} Hz, {_int(lp.get('cycles'))} cycles: wake-up lateness p50 "
              f"{_us(lat.get('p50'))}, p99 {_us(lat.get('p99'))}, p99.9 {_us(lat.get('p999'))}, max "
              f"{_us(lat.get('max'))}; {_int(lp.get('overruns'))} overruns (cycles that ended after the next "
              f"deadline). Final supervisor state: {s['supervisor']['final_state']} ({s['supervisor']['reason']}). "
              "The timeline's lateness panel shows every 10th cycle (what telemetry carries), so its peak can be "
              "far below this maximum.", "",
              "## Telemetry", "",
              f"Recorded by the monitor process: {s['telemetry']['received_state']} state, "
              f"{s['telemetry']['received_loop']} loop, {s['telemetry']['received_truth']} plant-truth samples, "
              f"{s['telemetry']['received_pictures']} C-obstacle pictures. Times in the plots are scenario time "
              "(0 = the hand starts moving); the controller stamps telemetry on CLOCK_MONOTONIC, on which the "
              f"scenario started at {_n(s['telemetry']['time_offset_s'], '.2f')} s.", "",
              "## Self-filter timing", "",
              "The perception worker removes the arm's own pixels at the configuration the loop estimated when "
              "the frame was *captured* (`ControllerService.joint_state_at(stamp)`, ~1 s of q history), not when "
              "it is processed 60+ ms later; otherwise a moving arm's trailing pixels map as a ghost C-obstacle "
              "right at q. The perceived nearest obstacle includes the table under the arm.", "",
              "## Commands sent", "",
              "What the director sent over Zenoh (`cmd/<op>`) and the controller's reply:", ""]
    for c in s["commands"]:
        lines.append(f"- `cmd/{c['op']}` {json.dumps(c['payload'])} → ok={c['reply'].get('ok')} "
                     f"{c['reply'].get('reason') or ''}")
    ck = s.get("camera_kill")
    if ck:
        lines += ["", "## Camera killed", "",
                  f"The camera process was stopped at t = {ck['killed_at_s']} s (scenario time); the controller "
                  f"reported vision lost at {ck['vision_lost_at_s']} s ({ck['detect_s']} s later). Fallback modes "
                  f"seen: {', '.join(ck['fallback_modes']) or 'none'}; hold reasons: "
                  f"{', '.join(ck['hold_reasons']) or 'none'}; the remembered map grew by up to "
                  f"{_n(ck['max_growth_m'], '.2f')} m; stiffness while vision was lost at most "
                  f"{_n(ck['max_stiffness_pct_while_lost'], '.0f')} %. With the camera dead the reference holds "
                  "until vision returns or an operator sends `release`, so targets after the kill are not "
                  "reached (docs/supervisor.md)."]
    lines += ["", "## Plots", ""] + [f"![{p}]({p})" for p in plots] + [""]
    path.write_text("\n".join(lines))


def _contact_lines(c: dict[str, Any]) -> str:
    if not c.get("enabled"):
        return "Contact detection (the momentum observer) was off in this run."
    res = c.get("residual") or {}
    thr, mx, p99 = res.get("threshold_nm"), res.get("max_nm"), res.get("p99_nm")
    fmt = lambda v: " / ".join(f"{x:.2f}" for x in v) if v else "-"  # noqa: E731
    text = (f"The momentum observer ran on every encoder sample ({_int(res.get('samples'))} while running): "
            f"|residual| max {fmt(mx)} Nm, p99 {fmt(p99)} Nm against the thresholds {fmt(thr)} Nm (joints 1 / 2 / "
            f"3). Detections: {c.get('detections', 0)}, of them without a touch in the plant's truth: "
            f"{c.get('false_detections', 0)}; reaction {'+'.join(c.get('reaction') or [])}.")
    for e in c.get("events") or []:
        if "link" in e:
            text += (f"\n- t = {e['t']} s: contact on link {e['link']} (joint {e['joint']} over its threshold, "
                     f"residual {e['residual_nm']} Nm) → {e['reaction']}"
                     + ("" if e.get("touch") else " — **no touch in the truth: a false detection**"))
        elif "resumed" in e:
            text += f"\n- t = {e['t']} s: resumed ({e['resumed']})"
    return text


def _n(x: float | None, fmt: str) -> str:
    return "-" if x is None else f"{x:{fmt}}"


def _us(x: Any) -> str:
    if x is None:
        return "-"
    x = float(x)
    return f"{x / 1e3:.1f} ms" if x >= 1000 else f"{x:.0f} µs"


def _cm(x: float | None) -> str:
    return "-" if x is None else f"{x * 100:.1f} cm"
