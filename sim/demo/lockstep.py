"""The demo: the whole simulated system through a sequence of point-to-point targets, with a report.

Plant + simulated boards + controller service in one process on an in-process ``virtual`` CAN bus, in
lock-step *paced to the wall clock*: every cycle waits for its real deadline (the loop driver, real
lateness), then runs the service and steps the plant by exactly one period. The physics is therefore
bit-for-bit reproducible (independent of machine load) while loop timing and Zenoh traffic are real.
Telemetry goes over a loopback Zenoh session to a second, in-process session that counts what it receives;
one target is sent as a Zenoh command and one malformed command is sent to show the refusal.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controller.config import Config
from controller.service.telemetry import decode, keys
from sim.runners.lockstep import LockstepRunner, TargetResult, evaluate_segment, sim_stats

#: point-to-point targets (rad) of the demo, inside the ±1 rad joint limits; the 4th is sent over Zenoh
DEMO_TARGETS: tuple[tuple[float, float, float], ...] = (
    (0.5, -0.3, 0.2),
    (-0.6, 0.5, -0.4),
    (0.0, 0.0, 0.0),
    (0.8, 0.6, -0.5),
    (-0.3, -0.7, 0.6),
)
#: stiffness policy per target: MAX, then V-VST (soft while moving, stiff at rest) set over Zenoh
DEMO_POLICIES: tuple[str, ...] = ("max", "max", "max", "max", "v_vst")
#: V-VST's range in this demo: the paper's 68-100 %. At the shipped 30 % (CF-VST's range, which is at 100 % in
#: free motion) V-VST left target 5 0.111 rad short against gravity (measured, docs/safety.md)
DEMO_MIN_PCT = 68.0
HOLD_S = 1.0  # time kept at each target after its reference has arrived


@dataclass
class TelemetryCounter:
    """The in-process subscriber: counts telemetry and keeps the last state/loop documents and replies."""

    state: int = 0
    loop: int = 0
    bad: int = 0
    replies: list[dict[str, Any]] = field(default_factory=list)
    last_state: dict[str, Any] | None = None
    last_loop: dict[str, Any] | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        try:
            doc = decode(sample.payload.to_bytes())
        except ValueError:
            with self.lock:
                self.bad += 1
            return
        with self.lock:
            if key.endswith("telemetry/state"):
                self.state += 1
                self.last_state = doc
            elif key.endswith("telemetry/loop"):
                self.loop += 1
                self.last_loop = doc
            elif key.endswith("cmd/reply"):
                self.replies.append(doc)


def _query(session: Any, key: str, payload: dict[str, Any] | str) -> dict[str, Any]:
    body = payload if isinstance(payload, str) else json.dumps(payload)
    for reply in session.get(key, payload=body.encode(), timeout=3.0):
        if reply.ok is not None:
            return dict(json.loads(reply.ok.payload.to_bytes()))
    return {"ok": False, "reason": "no reply"}


def run_demo(cfg: Config, out: Path, duration: float | None = None, paced: bool = True,
             progress: Any = print) -> dict[str, Any]:
    from dataclasses import replace

    from controller.service.remote import RemoteInterface
    from drivers.zenoh_session import free_tcp_port, open_session

    cfg = replace(cfg, stiffness=replace(cfg.stiffness, min_pct=DEMO_MIN_PCT))
    out.mkdir(parents=True, exist_ok=True)
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    svc_session = open_session(listen=[endpoint], connect=[])
    sub_session = open_session(connect=[endpoint])
    counter = TelemetryCounter()
    k = keys(cfg.zenoh.robot)
    subs = [sub_session.declare_subscriber(k[x], counter.on_sample) for x in ("state", "loop", "reply")]
    runner = LockstepRunner(cfg, record_s=(duration or 60.0) + 5.0)
    remote = RemoteInterface(runner.service, svc_session)
    svc = runner.service
    t0 = time.monotonic()
    results: list[TargetResult] = []
    policies: list[str] = []
    command_log: list[dict[str, Any]] = []

    def advance(seconds: float) -> None:
        if paced:
            runner.run_paced(seconds)
        else:
            runner.run(seconds)

    def ask(op: str, payload: dict[str, Any] | str) -> dict[str, Any]:
        """A Zenoh command while the loop keeps running (paced) in a helper thread."""
        box: dict[str, Any] = {}
        th = threading.Thread(target=lambda: box.update(_query(sub_session, f"{k['cmd']}/{op}", payload)))
        th.start()
        while th.is_alive():
            advance(0.02)
        command_log.append({"op": op, "payload": payload, "reply": box})
        return box

    rt = None
    if paced:  # SCHED_FIFO / mlockall / gc.freeze for this (the loop's) thread where permitted, quietly
        from controller.service.rt import prepare_thread

        rt = prepare_thread(cfg.loop.rt_priority, cfg.loop.lock_memory, quiet=True)
    try:
        time.sleep(0.3)  # let the two sessions connect before telemetry starts
        advance(0.2)
        if svc.supervisor.state.value != "ready":
            runner.start()
        progress(f"demo: boards ready at t = {runner.t:.2f} s (supervisor {svc.supervisor.state.value})")
        bad = ask("move", {"q": [0.0, 1.7, 0.0]})
        progress(f"demo: out-of-limit move refused as expected: {bad.get('reason')}")
        budget = duration if duration is not None else math.inf
        for i, target in enumerate(DEMO_TARGETS):
            policy = DEMO_POLICIES[i]
            if policy != svc.stiffness.name:
                rep = ask("stiffness", {"policy": policy, "id": f"demo-stiffness-{i + 1}"})
                progress(f"demo: stiffness policy {policy} set over Zenoh: ok={rep.get('ok')}")
            i0, t_cmd, q_start = runner.recorder.n, runner.t, svc.estimator.q.copy()
            if i == 3:
                rep = ask("move", {"q": list(target), "id": "demo-4"})
                progress(f"demo: target {i + 1} sent over Zenoh: ok={rep.get('ok')} state={rep.get('state')}")
            else:
                svc.move_to(target)
                advance(runner.period)
            seg = svc.trajectory.duration + HOLD_S
            if runner.t + seg > budget:
                progress(f"demo: --duration {duration:g} s reached, skipping the remaining targets")
                break
            advance(max(0.0, seg - (runner.t - t_cmd)))
            rec = runner.recorder
            res = evaluate_segment(rec.series("t")[i0:], rec.series("q")[i0:], q_start, np.array(target),
                                   cfg.control.target_tolerance_rad, t_cmd)
            results.append(res)
            policies.append(str(svc.stiffness.name))
            progress(f"demo: target {i + 1}/{len(DEMO_TARGETS)} {list(target)} ({policy}): reached={res.reached} "
                     f"error {res.final_error_rad:.4f} rad, overshoot {res.overshoot_pct:.2f} %, settling "
                     f"{res.settling_time_s if res.settling_time_s is not None else float('nan'):.2f} s")
        remote.publisher.publish_loop_now(runner.t)
        time.sleep(0.3)  # the last telemetry in flight
    finally:
        if rt is not None:
            from controller.service.rt import restore_thread

            restore_thread()
        remote.close()
        for s in subs:
            s.undeclare()
        sub_session.close()
        svc_session.close()
        runner.close()
    wall = time.monotonic() - t0
    loop = svc.stats.summary()
    summary: dict[str, Any] = {
        "mode": "lock-step paced to the wall clock (virtual CAN bus, loopback Zenoh)" if paced else
                "lock-step on simulated time (virtual CAN bus, loopback Zenoh)",
        "targets": [{**r.as_dict(), "stiffness_policy": p} for r, p in zip(results, policies, strict=True)],
        "all_reached": bool(results) and all(r.reached for r in results),
        "loop": {
            "rate_hz": svc.rate_hz,
            "lateness_us": loop["lateness_us"],
            "overruns": loop["overruns"],
            "missed_periods": loop["missed_periods"],
            "compute_us": sim_stats(runner),
            "step_compute_us": {k2: v for k2, v in loop["compute_us"].items()  # type: ignore[attr-defined]
                                if k2 in ("p50", "p99")},
            "cycles": loop["cycles"],
        },
        "telemetry": {"queued": svc.telemetry.put_count, "dropped": svc.telemetry.dropped,
                      "published": remote.publisher.published, "received_state": counter.state,
                      "received_loop": counter.loop, "undecodable": counter.bad,
                      "decimation": cfg.zenoh.telemetry_decimation},
        "commands": command_log,
        "supervisor": {"final_state": svc.supervisor.state.value,
                       "transitions": [{"t": round(t, 3), "state": s.value, "reason": r}
                                       for t, s, r in svc.supervisor.transitions]},
        "rt": rt.as_dict() if rt is not None else None,
        "gains": {"kp": list(cfg.control.kp_nm_per_rad), "kd": list(cfg.control.kd_nms_per_rad)},
        "sim_time_s": round(runner.t, 3),
        "wall_time_s": round(wall, 2),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    lat = svc.stats.lateness[: min(svc.stats.cycles, svc.stats.capacity)] * 1e6
    comp = runner.controller_compute[: min(runner.steps, runner.controller_compute.size)] * 1e6
    from sim.demo.plots import write_plots

    plots = write_plots(out, runner.recorder, lat, comp, summary, cfg)
    write_report(out / "report.md", summary, plots)
    return summary


def write_report(path: Path, s: dict[str, Any], plots: list[str]) -> None:
    lp = s["loop"]
    lines = [
        "# softarm demo", "",
        f"Mode: {s['mode']}. Simulated {s['sim_time_s']} s in {s['wall_time_s']} s of wall time; "
        f"Arimoto gains kp = {s['gains']['kp']}, kd = {s['gains']['kd']}; stiffness MAX, then V-VST for the "
        "last target (set over Zenoh).", "",
        "## Targets", "",
        "| # | q_target (rad) | stiffness | reached | final error (rad) | overshoot (%) | settling (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, t in enumerate(s["targets"]):
        lines.append(f"| {i + 1} | {t['q_target']} | {t['stiffness_policy']} | {'yes' if t['reached'] else 'NO'} "
                     f"| {t['final_error_rad']:.4f} | {t['overshoot_pct']:.2f} | {t['settling_time_s']} |")
    lines += [
        "", "Overshoot: the largest travel past the target of any joint that moved more than 0.05 rad, in % of "
        "its travel. Settling: from the command until every joint stays within the target tolerance.", "",
        "## Loop", "",
        f"{lp['rate_hz']:g} Hz, {lp['cycles']} cycles: wake-up lateness p50 {lp['lateness_us']['p50']} µs, "
        f"p99 {lp['lateness_us']['p99']} µs, p99.9 {lp['lateness_us']['p999']} µs, max {lp['lateness_us']['max']} µs; "
        f"{lp['overruns']} overruns ({lp['missed_periods']} periods skipped). Controller compute per cycle p50 "
        f"{lp['compute_us']['p50']} µs, p99 {lp['compute_us']['p99']} µs (the whole step incl. boards and plant: "
        f"p50 {lp['step_compute_us']['p50']} µs).", "",
        "## Telemetry and commands", "",
        f"{s['telemetry']['published']} state samples published (decimation {s['telemetry']['decimation']}), "
        f"{s['telemetry']['received_state']} received by the in-process subscriber, "
        f"{s['telemetry']['received_loop']} loop reports, {s['telemetry']['dropped']} dropped by the queue.", "",
    ]
    for c in s["commands"]:
        lines.append(f"- `cmd/{c['op']}` {json.dumps(c['payload'])} → ok={c['reply'].get('ok')} "
                     f"{c['reply'].get('reason') or ''}")
    lines += ["", "## Plots", ""] + [f"![{p}]({p})" for p in plots] + [""]
    path.write_text("\n".join(lines))
