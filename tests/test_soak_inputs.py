"""A bounded soak of hostile inputs against the running processes (issue 14): canhub, the simulated plant and
boards, and the controller with perception, wired as ``softarm demo`` wires them (CAN through a udp_hub on
127.0.0.1, no root), with per-run identities. For ~8 s at once: random CAN frames on the bus; the issue's
hostile command payloads and random bytes from an *authenticated operator* (so they reach the validator);
hostile depth frames from the *camera* identity (32 MiB, wrong camera, replays, stale/future stamps, wrong
unit, garbage); an anonymous peer trying to command, read and inject.

Asserted throughout: a CAN sniffer sees every valve setpoint inside [0, p_max]; the loop keeps >= 90 % of the
cycles it ran in an equally long window without inputs just before; every operator ``get`` is answered; the
processes stay up and exit 0; the refusals are counted by reason. The figures are written as JSON to
``$SOFTARM_SOAK_JSON`` when set (docs/faults.md).
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from waiting import wait_for as _wait

from controller.config import dump_config, load_config
from controller.service.auth import make_credentials

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
SOAK_S = 8.0
BIG = "9" * 400
HOSTILE = [f'{{"q": [{BIG}, 0.2, 0.1]}}'.encode(), f'{{"q": [{"9" * 5000}, 0.2, 0.1]}}'.encode(),
           f'{{"q": [0, 0, 0], "id": {BIG}}}'.encode(), b'{"q": ' + b"[" * 3000 + b"]" * 3000 + b"}",
           f'{{"policy": "constant", "pct": {BIG}}}'.encode(), b"x" * (1 << 20), b"\xff\xfe{\x00",
           '{"q": [0, 0, 0]}'.encode("utf-16"), b'{"q": [NaN, 0, 0]}', b'{"q": [0, 0, 1e999]}']

pytestmark = pytest.mark.realtime
#: which input classes the soak sends (docs/faults.md measures them one at a time with this variable):
#: can, cmd, depth, anon (the default: all four at once), depth32 (only 32 MiB frames), cmd1m (only 1 MB commands)
MIX = set(os.environ.get("SOFTARM_SOAK_MIX", "can,cmd,depth,anon").split(","))


def test_soak_hostile_inputs_at_running_processes(tmp_path: Path) -> None:
    from drivers.camera.wire import HEADER, HEADER_SIZE, MAGIC, DepthFrame, depth_key, encode_frame
    from drivers.can import open_bus
    from drivers.can import protocol as p
    from drivers.can.codec import ValveCmdCodec
    from drivers.zenoh_session import free_tcp_port, open_session
    from sim.demo.node import PLANT_RT_PRIORITY
    from sim.procs.hub import HUB_RT_PRIORITY, await_hub_address, hub_args
    from sim.procs.netns import fifo_prefix, stop_processes

    creds = make_credentials(tmp_path / "zenoh")
    pw = dict(ln.split(":") for ln in creds.dictionary_file.read_text().split())
    procs: dict[str, subprocess.Popen[bytes]] = {}
    logs = tmp_path / "logs"
    logs.mkdir()

    def start(name: str, argv: list[str], prefix: list[str] | None = None) -> subprocess.Popen[bytes]:
        out, err = open(logs / f"{name}.out", "wb"), open(logs / f"{name}.err", "wb")  # noqa: SIM115
        procs[name] = subprocess.Popen([*(prefix or []), PY, *argv], cwd=ROOT, stdout=out, stderr=err)
        out.close()
        err.close()
        return procs[name]

    sessions: list[Any] = []
    figures: dict[str, Any] = {}
    try:
        # as softarm demo starts them: the hub and the simulated boards stand in for a bus and boards with their
        # own CPUs, so SCHED_FIFO where permitted — on an ordinary scheduler a loaded host delays their replies
        # past one period, the controller (rightly) refuses them as late and the feedback goes stale
        start("canhub", hub_args(), prefix=fifo_prefix(HUB_RT_PRIORITY))
        hub = await_hub_address(procs["canhub"], logs / "canhub.out")
        ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        base = load_config()
        from dataclasses import replace

        cfg = replace(base, bus=replace(base.bus, interface="udp_hub", channel=hub),
                      boards=replace(base.boards, feedback_timeout_ms=100.0, watchdog_timeout_ms=100.0),
                      perception=replace(base.perception, enabled=True, grid=16, cache_dir=str(tmp_path / "cache")),
                      flight_recorder=replace(base.flight_recorder, dir=str(tmp_path / "flight")),
                      zenoh=replace(base.zenoh, listen=(ep,), connect=(), config_file=str(creds.controller_file)))
        conf = tmp_path / "ctl.yaml"
        conf.write_text(dump_config(cfg))
        start("plant", ["-m", "softarm", "sim", "plant", "--config", str(conf), "--duration", str(SOAK_S + 60)],
              prefix=fifo_prefix(PLANT_RT_PRIORITY))
        start("controller", ["-m", "softarm", "controller", "--config", str(conf), "--duration", str(SOAK_S + 50),
                             "--status-json", str(tmp_path / "status.json")])

        def peer(user: str | None) -> Any:
            extra = {} if user is None else {"transport/auth/usrpwd/user": user,
                                             "transport/auth/usrpwd/password": pw[user]}
            s = open_session(connect=[ep], extra=extra)
            sessions.append(s)
            return s

        key = f"softarm/{cfg.zenoh.robot}"

        def get(s: Any, k: str, payload: bytes = b"{}", timeout: float = 3.0) -> list[dict[str, Any]]:
            return [json.loads(r.ok.payload.to_bytes()) for r in s.get(k, payload=payload, timeout=timeout)
                    if r.ok is not None]

        # the sniffer: every valve setpoint on the bus, from the start
        sniff = open_bus("udp_hub", hub, cfg.bus.bitrate)
        valve_ids = {ValveCmdCodec(v.node_id).can_id: ValveCmdCodec(v.node_id) for v in cfg.boards.valve}
        setpoints: list[tuple[float, float]] = []
        sniff_stop = threading.Event()
        fb_ids = {p.ENCODER_FB_BASE + cfg.boards.encoder_node_id: "encoder",
                  **{p.PRESSURE_FB_BASE + v.node_id: f"pressure_{v.node_id}" for v in cfg.boards.valve}}
        #: per feedback id, arrival times (here) of the replies that answer one of the two newest SYNCs seen
        #: here — what the plant's boards really sent on time, whatever the controller then made of them
        on_time: dict[str, list[float]] = {n: [] for n in fb_ids.values()}
        recent_syncs: list[int] = []

        def sniffer() -> None:
            from controller.service.rt import set_fifo

            set_fifo(60)  # where permitted: below the hub, boards and loop, above the host's ordinary load, so the
            while not sniff_stop.is_set():  # arrival times here are the bus's, not this process's scheduling
                m = sniff.recv(0.1)
                if m is None:
                    continue
                if m.arbitration_id in valve_ids and len(m.data) == p.VALVE_CMD_DLC:
                    _, _, a, b = valve_ids[m.arbitration_id].decode(m.data)
                    setpoints.append((a, b))
                elif m.arbitration_id == p.SYNC_ID and len(m.data) == 1 and not m.is_extended_id:
                    recent_syncs[:] = [*recent_syncs[-1:], m.data[0]]
                elif m.arbitration_id in fb_ids and len(m.data) > 1 and not m.is_extended_id \
                        and m.data[1] in recent_syncs:
                    on_time[fb_ids[m.arbitration_id]].append(time.monotonic())

        def largest_gap_ms(ts: list[float], lo: float, hi: float) -> float | None:
            w = [t for t in ts if lo <= t <= hi]
            return round(1e3 * max((b - a for a, b in zip(w[:-1], w[1:], strict=True)), default=0.0), 1) if w else None

        th = threading.Thread(target=sniffer, daemon=True)
        th.start()
        op, cam, anon, viewer = peer("operator"), peer("camera"), peer(None), peer("viewer")
        samples: list[tuple[float, float]] = []  # (arrival, lateness_us) of every telemetry/state sample

        def on_state(x: Any) -> None:
            doc = json.loads(x.payload.to_bytes())
            samples.append((time.monotonic(), float(doc.get("lateness_us") or 0.0)))

        state_sub = viewer.declare_subscriber(f"{key}/telemetry/state", on_state)  # noqa: F841 - kept alive
        def ready() -> bool:  # a loaded host can fault the start-up (stale feedback): reset, as an operator would
            states = [s.get("state") for s in get(op, f"{key}/status", timeout=1.0)]
            if "fault" in states:
                get(op, f"{key}/cmd/reset")
            return any(s in ("ready", "running") for s in states)

        assert _wait(ready, 120.0), (logs / "controller.err").read_text()[-3000:]
        assert get(op, f"{key}/cmd/move", b'{"q": [0.3, -0.2, 0.1]}')[0]["ok"]
        # the baseline: the same processes, no hostile input, as long as the soak (the host's own share)
        stb, tb = get(op, f"{key}/status")[0], time.monotonic()
        time.sleep(SOAK_S)
        st0, t0 = get(op, f"{key}/status")[0], time.monotonic()
        base_share = (st0["loop"]["cycles"] - stb["loop"]["cycles"]) / (cfg.loop.rate_hz * (t0 - tb))
        base_overruns = st0["loop"]["overruns"] - stb["loop"]["overruns"]
        W, H = cfg.camera.width, cfg.camera.height
        rng = random.Random(14)
        counts = {"can": 0, "cmd_put": 0, "cmd_get": 0, "cmd_get_answered": 0, "depth": 0, "anonymous": 0}

        can_p = subprocess.Popen([PY, "-m", "sim.faults.fuzz", "can", "--config", str(conf), "--count",
                                  str(int(SOAK_S * 800) if "can" in MIX else 0), "--rate", "800", "--seed", "14"],
                                 cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs["canfuzz"] = can_p  # type: ignore[assignment]
        dk = depth_key(cfg.zenoh.robot, cfg.camera.name)
        good = encode_frame(DepthFrame(cfg.camera.name, 10**6, time.time(), cfg.camera.depth_unit_m,
                                       np.full((H, W), 3900, np.uint16)))  # stamped now: fresh for 1 s
        huge = HEADER.pack(MAGIC, 1, HEADER_SIZE, b"cam0", 1, time.time(), 4096, 4096, 0.001, 0) + bytes(
            2 * 4096 * 4096)
        unanswered: list[tuple[str, bytes, int]] = []

        def perception() -> dict[str, float]:
            return dict(get(op, f"{key}/status")[0]["vision"].get("perception", {}))

        if "depth" in MIX:  # one good frame, processed, then its exact replay (refused: seq_replay)
            cam.put(dk, good)
            assert _wait(lambda: perception().get("frames_processed", 0) >= 1, 20.0), perception()
        t_end = time.monotonic() + SOAK_S
        seq = 10**6 + 1
        i = 0
        while time.monotonic() < t_end:
            i += 1
            payload = rng.choice(HOSTILE) if rng.random() < 0.5 else rng.randbytes(rng.randrange(1, 300))
            opname = rng.choice(["move", "stiffness", "stop", "bogus", "x" * 200])
            if "cmd1m" in MIX:
                payload, opname = b"x" * (1 << 20), "move"
            if "cmd" not in MIX and "cmd1m" not in MIX:
                pass
            elif rng.random() < 0.7:
                op.put(f"{key}/cmd/{opname}" if opname != "stop" else f"{key}/cmd/bogus", payload)
                counts["cmd_put"] += 1
            else:
                counts["cmd_get"] += 1
                reps = get(op, f"{key}/cmd/{opname}" if opname != "stop" else f"{key}/cmd/bogus", payload, 6.0)
                counts["cmd_get_answered"] += len(reps)
                if not reps:
                    unanswered.append((opname[:20], payload[:40], len(payload)))
            kind = i % 6
            now = time.time()
            zero = np.zeros((H, W), np.uint16)
            name = cfg.camera.name
            frame = {0: good if i % 12 == 0 else encode_frame(  # an exact replay; its sequence, freshly stamped
                         DepthFrame(name, 10**6, now, cfg.camera.depth_unit_m, zero)),
                     1: encode_frame(DepthFrame("cam9", seq, now, 0.001, zero)),
                     2: encode_frame(DepthFrame(name, seq, now - 3600.0, 0.001, zero)),
                     3: encode_frame(DepthFrame(name, seq, 1.7e308, 0.001, zero)),
                     4: encode_frame(DepthFrame(name, seq, now, 1.0, zero)),
                     5: huge if i % 120 == 5 else rng.randbytes(rng.randrange(1, 4000))}[kind]
            seq += 1
            if "depth32" in MIX and i % 25 == 0:  # one 32 MiB frame every ~0.5 s
                cam.put(dk, huge)
                counts["depth"] += 1
            if "depth" in MIX:
                cam.put(dk, frame)
                counts["depth"] += 1
            if "anon" in MIX and i % 10 == 0:
                anon.put(f"{key}/cmd/stop", b"{}")
                anon.put(dk, good)
                counts["anonymous"] += 2
            time.sleep(0.02)
        can_out, can_err = can_p.communicate(timeout=60)
        assert can_p.returncode == 0, can_err[-2000:]
        counts["can"] = json.loads(can_out.strip().splitlines()[-1])["sent"]
        figures_mix = sorted(MIX)
        time.sleep(0.5)
        st1, t1 = get(op, f"{key}/status")[0], time.monotonic()
        sniff_stop.set()
        th.join(2.0)
        sniff.shutdown()
        for name in ("controller", "plant"):
            assert procs[name].poll() is None, f"{name} died: " + (logs / f"{name}.err").read_text()[-3000:]
        # the loop kept its rate: cycles over the soak against the configured rate
        cycles = st1["loop"]["cycles"] - st0["loop"]["cycles"]
        rate_share = cycles / (cfg.loop.rate_hz * (t1 - t0))
        pmax = cfg.pressure.p_max_bar
        bad = [s for s in setpoints if not (0.0 <= s[0] <= pmax + 1e-9 and 0.0 <= s[1] <= pmax + 1e-9)]
        per = st1["vision"].get("perception", {})
        figures = {"mix": figures_mix, "inputs": counts, "setpoints_seen": len(setpoints),
                   "setpoints_out_of_range": len(bad),
                   "loop_cycles": cycles, "loop_rate_share": round(rate_share, 4),
                   "baseline_rate_share": round(base_share, 4), "run_lateness_us": st1["loop"]["lateness_us"],
                   "overruns": st1["loop"]["overruns"] - st0["loop"]["overruns"], "baseline_overruns": base_overruns,
                   "sampled_lateness_max_us": max((v for t, v in samples if t0 <= t <= t1), default=None),
                   "baseline_sampled_lateness_max_us": max((v for t, v in samples if tb <= t <= t0), default=None),
                   "telemetry_samples": len(samples),
                   "transitions": [(tr["state"], tr["reason"]) for tr in st1["transitions"]],
                   "state": st1["state"], "reason": st1["reason"],
                   "bus_counters": {k: st1["bus_counters"][k] - st0["bus_counters"].get(k, 0)
                                    for k in st1["bus_counters"]},
                   "commands_refused": {k: v - st0.get("commands_rejected_by", {}).get(k, 0)
                                        for k, v in st1.get("commands_rejected_by", {}).items()},
                   "depth_refused": {k: v for k, v in per.items() if k.startswith("rejected_")},
                   "depth_processed": per.get("frames_processed"), "plausibility": st1.get("plausibility"),
                   # the longest single input the command gateway handled: what an input can hold the GIL for
                   "gateway": st1.get("gateway"),
                   # the largest gap between on-time replies the boards really sent (seen on the bus): if it
                   # stays far below the feedback timeout, a "feedback stale" fault was the controller refusing
                   # frames, not the plant or the hub delaying them
                   "feedback_gap_ms": {n: largest_gap_ms(ts, t0, t1) for n, ts in on_time.items()},
                   "baseline_feedback_gap_ms": {n: largest_gap_ms(ts, tb, t0) for n, ts in on_time.items()},
                   "fault_times": [round(tr["t"] - t0, 3) for tr in st1["transitions"] if tr["state"] == "fault"]}
        assert not bad, bad[:5]
        assert len(setpoints) > cfg.loop.rate_hz * SOAK_S * 0.5 * len(valve_ids)
        # >= 90 % of the rate the same processes kept without the inputs just before (on an idle host: ~100 %;
        # on a host shared with other work the baseline says what the host left over)
        assert rate_share >= 0.9 * min(1.0, base_share), figures
        assert counts["cmd_get_answered"] == counts["cmd_get"], (counts, unanswered)
        if "cmd" in MIX and "commands_rejected_by" in st1:  # counted by kind in the gateway (process or thread)
            assert sum(figures["commands_refused"].values()) > 0 and "number" in figures["commands_refused"]
        if "depth" in MIX:
            assert per.get("rejected_camera_id", 0) > 0 and per.get("rejected_stamp_old", 0) > 0
            assert per.get("rejected_stamp_future", 0) > 0 and per.get("rejected_depth_unit", 0) > 0
            assert per.get("rejected_seq_replay", 0) > 0
        assert per.get("frames_processed", 0) <= 1  # only the first of the replayed frames was ever good
    finally:
        for s in sessions:
            s.close()
        live = [pr for pr in procs.values() if pr.poll() is None]
        stop_processes(live, 10.0)
        out = os.environ.get("SOFTARM_SOAK_JSON")
        if out and figures:
            Path(out).write_text(json.dumps(figures, indent=2))
    assert procs["controller"].returncode == 0, (logs / "controller.err").read_text()[-3000:]
    assert json.loads((tmp_path / "status.json").read_text())["loop"]["cycles"] > 0
