"""The bus as the wire sees it: SYNC jitter, SYNC-to-feedback latency, late replies, clean-stop EMCY.

Three processes as in deployment — ``softarm sim canhub --log`` (medium mode: serialised at the bit rate,
arbitration by id; the log stamps every frame with the end of its last bit on the modelled wire,
CLOCK_MONOTONIC), ``softarm sim plant``, ``softarm controller --duration S``. Per configuration:

* SYNC jitter: |interval between consecutive SYNCs − period| (p50/p99/max, µs);
* SYNC-to-feedback latency: wire time of ENCODER_FB echoing SYNC k − wire time of SYNC k;
* late replies per 10 000 cycles: the controller's own count (``late_reply``: answered an older SYNC than the
  one before the newest) and the wire's (encoder feedback on the wire after the next SYNC);
* EMCY frames (not error resets) during the run and its clean stop (must be 0);
* the hub's counters (frames on the wire, drops by reason).

``python benchmarks/bus_timing.py [--seconds S]`` writes benchmarks/bus_timing.json. Run it on a quiet
machine for figures worth comparing; the JSON records ``os.getloadavg()`` at the start and end.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

CONFIGS = (
    {"name": "500 Hz classic", "rate": 500.0, "divider": 1, "fd": False},
    {"name": "1 kHz classic, feedback_divider 2", "rate": 1000.0, "divider": 2, "fd": False},
    {"name": "1 kHz CAN FD 1/5 Mbit/s", "rate": 1000.0, "divider": 1, "fd": True},
)


def _pct(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    p = np.percentile(x, [50.0, 99.0])
    return {"p50": round(float(p[0]), 1), "p99": round(float(p[1]), 1), "max": round(float(x.max()), 1),
            "n": int(x.size)}


def run_one(c: dict[str, Any], seconds: float) -> dict[str, Any]:
    import can

    from drivers.can import protocol as p
    from sim.procs.hub import HUB_RT_PRIORITY, await_hub_address
    from sim.procs.netns import fifo_prefix, stop_processes

    py = sys.executable
    with contextlib.ExitStack() as stack:
        td = Path(stack.enter_context(tempfile.TemporaryDirectory()))
        procs: list[subprocess.Popen[bytes]] = []
        stack.callback(stop_processes, procs)
        valves = "".join(f"  - {{node_id: {n}, joint: {n - 1}, feedback_divider: {c['divider']}}}\n" for n in (1, 2, 3))
        base = (f"loop:\n  rate_hz: {c['rate']}\nboards:\n  valve:\n{valves}"
                f"bus:\n  fd: {'true' if c['fd'] else 'false'}\n"
                "perception:\n  enabled: false\n")  # no camera on this bench (on by default)
        (td / "hub.yaml").write_text(base)
        hub_out = td / "hub.out"
        with open(hub_out, "wb") as f:
            procs.append(subprocess.Popen([*fifo_prefix(HUB_RT_PRIORITY), py, "-m", "softarm", "sim", "canhub",
                                           "--config", str(td / "hub.yaml"), "--listen", "127.0.0.1:0",
                                           "--stats", "0", "--log", str(td / "wire.log")], stdout=f,
                                          stderr=subprocess.DEVNULL))
        hub = await_hub_address(procs[-1], hub_out)
        conf = td / "bench.yaml"
        conf.write_text(base.replace("bus:\n", f"bus:\n  interface: udp_hub\n  channel: \"{hub}\"\n"))
        procs.append(subprocess.Popen([*fifo_prefix(70), py, "-m", "softarm", "sim", "plant", "--config", str(conf),
                                       "--duration", str(seconds + 8)], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
        time.sleep(1.0)
        status_file = td / "status.json"
        ctl = subprocess.run([py, "-m", "softarm", "controller", "--config", str(conf), "--duration", str(seconds),
                              "--no-telemetry", "--status-json", str(status_file)], capture_output=True,
                             timeout=seconds + 120)
        time.sleep(0.3)  # three watchdog periods after the stop: any trip would have sent its EMCY by now
        stop_processes(procs)  # SIGTERM: the hub writes its wire log and its counters
        procs.clear()
        frames: list[tuple[float, int, int]] = []
        for m in can.LogReader(str(td / "wire.log")):
            d = m.data
            frames.append((m.timestamp, m.arbitration_id,
                           (d[0] | d[1] << 8) if len(d) >= 2 else (d[0] if d else -1)))
        if ctl.returncode != 0:
            raise RuntimeError(f"controller failed: {ctl.stderr.decode()[-2000:]}")
        status = json.loads(status_file.read_text())
        hub_stats: dict[str, Any] = {}
        for line in hub_out.read_text().splitlines():
            if line.startswith("canhub: stopped: "):
                hub_stats = json.loads(line[len("canhub: stopped: "):])
    period = 1.0 / c["rate"]
    sync = [(t, v & 0xFF) for t, cid, v in frames if cid == p.SYNC_ID]
    ts = np.array([t for t, _ in sync])
    jitter = np.abs(np.diff(ts) - period) * 1e6 if ts.size > 1 else np.zeros(0)
    sync_time: dict[int, float] = {}
    lat, late_wire, n_fb = [], 0, 0
    enc_id = p.ENCODER_FB_BASE + 10
    last_sync = 0
    for t, cid, v in frames:
        if cid == p.SYNC_ID:
            sync_time[v & 0xFF] = t
            last_sync = v & 0xFF
        elif cid == enc_id:
            echo = (v >> 8) & 0xFF
            n_fb += 1
            if echo in sync_time:
                lat.append((t - sync_time[echo]) * 1e6)
            if echo != last_sync:  # a newer SYNC went out before this answer arrived
                late_wire += 1
    cmd_ids = {p.VALVE_CMD_BASE + n for n in (1, 2, 3)}
    t_last_cmd = max((t for t, cid, _ in frames if cid in cmd_ids), default=0.0)  # the clean stop's safe setpoints
    emcys = [t for t, cid, v in frames if p.EMCY_BASE < cid <= p.EMCY_BASE + 127 and v != 0]
    emcy_stop = sum(1 for t in emcys if t > t_last_cmd)  # a watchdog the stop did not beat
    emcy_run = len(emcys) - emcy_stop  # trips during the run (a stalled, loaded host)
    cycles = int(status["loop"]["cycles"])
    bc = status["bus_counters"]
    return {"config": c["name"], "rate_hz": c["rate"], "seconds": seconds, "cycles": cycles,
            "sync_jitter_us": _pct(jitter), "sync_to_encoder_feedback_us": _pct(np.array(lat)),
            "late_replies_per_10k_cycles_controller": round(bc["late_reply"] / max(cycles, 1) * 1e4, 2),
            "late_reply_cycles_total": bc["late_reply_cycles"],
            "late_replies_per_10k_encoder_frames_wire": round(late_wire / max(n_fb, 1) * 1e4, 2),
            "emcy_after_clean_stop": emcy_stop, "emcy_during_run": emcy_run, "final_state": status["state"],
            "final_reason": status["reason"],
            "loop_lateness_us": status["loop"]["lateness_us"], "controller_bus_counters": bc, "hub": hub_stats}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--only", type=int, default=None, help="index into CONFIGS")
    args = ap.parse_args()
    out: dict[str, Any] = {"what": "SYNC jitter / SYNC-to-feedback latency / late replies / clean-stop EMCY "
                                   "through the udp_hub medium (1 Mbit/s), wire times from the hub's log",
                           "command": "python benchmarks/bus_timing.py --seconds " + f"{args.seconds:g}",
                           "loadavg_start": os.getloadavg(), "results": []}
    for i, c in enumerate(CONFIGS):
        if args.only is not None and i != args.only:
            continue
        r = run_one(c, args.seconds)
        print(json.dumps({k: r[k] for k in r if k not in ("controller_bus_counters", "hub")}), flush=True)
        out["results"].append(r)
    out["loadavg_end"] = os.getloadavg()
    Path(__file__).with_suffix(".json").write_text(json.dumps(out, indent=1), encoding="utf-8")


if __name__ == "__main__":
    main()
