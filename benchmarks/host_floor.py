"""What this host allows a real-time loop before any controller code runs: the floor under issue 16's targets.

    python benchmarks/host_floor.py --seconds 60 --json benchmarks/host_floor.json

The service's own loop mechanics (``FixedRateLoop`` on ``WallClock`` with ``loop.spin_us``, the loop thread
set up by ``prepare_thread``: SCHED_FIFO 80, mlockall, gc.freeze) at 1 kHz, with a body that does nothing but
burn a fixed amount of CPU — 0 µs, and the 40 / 220 µs that the controller's cycle costs without and with
the bus transport (``softarm bench loop``: null bus p50 ~40 µs, hub p50 ~220 µs). No bus, no other process
of ours, no GIL contention: what remains is the kernel's wake-up, the hypervisor's steal and the other
vCPU's load. If this floor already breaks a target (lateness p99 ≤ 100 µs, p99.9 ≤ 500 µs, ≤ 10 overruns per
minute), no controller code can meet it on this host. Run it alone on a quiet machine; the JSON records the
load average and the host's steal time over each run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controller.config import load_config  # noqa: E402
from controller.service.clock import WallClock  # noqa: E402
from controller.service.loop import FixedRateLoop, LoopStats  # noqa: E402
from controller.service.rt import prepare_thread, restore_thread  # noqa: E402


def steal_s() -> float:
    """All CPUs' steal time so far (s; /proc/stat, USER_HZ ticks)."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def one(rate_hz: float, seconds: float, burn_us: float) -> dict[str, Any]:
    cfg = load_config()
    stats = LoopStats(rate_hz, capacity=int(rate_hz * seconds) + 16)
    burn = burn_us * 1e-6

    def body(_now: float) -> None:
        if burn > 0:
            end = time.perf_counter() + burn
            while time.perf_counter() < end:
                pass

    loop = FixedRateLoop(body, WallClock(cfg.loop.spin_us * 1e-6), rate_hz, stats)
    box: list[Any] = []

    def run() -> None:
        box.append(prepare_thread(cfg.loop.rt_priority, cfg.loop.lock_memory, quiet=True))
        try:
            loop.run(duration=seconds)
        finally:
            restore_thread()

    load0, st0 = os.getloadavg(), steal_s()
    th = threading.Thread(target=run, name="floor-loop")
    th.start()
    th.join()
    s = stats.summary()
    rt = box[0].as_dict() if box else {}
    return {"rate_hz": rate_hz, "burn_us": burn_us, "seconds": seconds, "cycles": s["cycles"],
            "lateness_us": s["lateness_us"], "compute_us": s["compute_us"], "overruns": s["overruns"],
            "overruns_per_min": round(float(s["overruns"]) / seconds * 60.0, 1),  # type: ignore[arg-type]
            "missed_periods": s["missed_periods"], "host_steal_ms": round((steal_s() - st0) * 1e3, 1),
            "load_avg_before": [round(x, 2) for x in load0], "load_avg_after": [round(x, 2) for x in os.getloadavg()],
            "sched_fifo": rt.get("sched_fifo"), "memory_locked": rt.get("memory_locked")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--burn-us", type=float, nargs="+", default=[0.0, 40.0, 220.0])
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    runs = []
    for b in args.burn_us:
        r = one(args.rate, args.seconds, b)
        lt, cp = r["lateness_us"], r["compute_us"]
        print(f"{args.rate:g} Hz, body {b:g} µs: lateness p50/p99/p99.9/max {lt['p50']}/{lt['p99']}/{lt['p999']}/"
              f"{lt['max']} µs, compute p99 {cp['p99']} µs, overruns {r['overruns']} ({r['overruns_per_min']}/min), "
              f"host steal {r['host_steal_ms']} ms, SCHED_FIFO {r['sched_fifo']}", flush=True)
        runs.append(r)
    doc = {"benchmark": "host_floor", "command": "python benchmarks/host_floor.py " + " ".join(argv or sys.argv[1:]),
           "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "runs": runs,
           "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()}}
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
