"""The real-time demo, N times in a row: does the whole system hold the boards' watchdog and the feedback
timeout? (issue: ``softarm demo`` at 50 ms, no fault in 20 of 20 runs.)

    python benchmarks/demo_runs.py --runs 20 --watchdog-ms 50 --json benchmarks/demo_runs.json

Each run is ``softarm demo --out <tmp> --watchdog-ms MS`` in a fresh process; from its summary.json it keeps the
supervisor's final state and reason, whether both targets were reached, contact, the loop's lateness and
overruns, and the host's load. Run it alone on a quiet machine: the figure is about the host as much as about
the code, and the JSON records the load before and after every run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def steal_s() -> float:
    """All CPUs' steal time so far (s): time the hypervisor ran something else on this VM's CPUs."""
    try:
        with open("/proc/stat") as f:
            return int(f.readline().split()[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def one(i: int, watchdog_ms: float, keep: Path | None, scene: str | None = None) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="softarm-demo-run-") as tmp:
        out = Path(tmp) / "demo"
        load0 = os.getloadavg()[0]
        steal0 = steal_s()
        t0 = time.monotonic()
        cmd = [sys.executable, "-m", "softarm", "demo", "--out", str(out), "--watchdog-ms", str(watchdog_ms)]
        if scene is not None:
            cmd += ["--scene", scene]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        wall = time.monotonic() - t0
        row: dict[str, Any] = {"run": i, "exit_code": p.returncode, "wall_s": round(wall, 1),
                               "load_before": round(load0, 2), "load_after": round(os.getloadavg()[0], 2)}
        try:
            s = json.loads((out / "summary.json").read_text())
        except (OSError, ValueError) as e:
            row.update(fault=True, reason=f"no summary.json ({e}); stderr: {p.stderr[-400:]}")
            return row
        sup, lp = s.get("supervisor", {}), s.get("loop", {})
        row.update(final_state=sup.get("final_state"), reason=sup.get("reason"),
                   fault=sup.get("final_state") == "fault", all_reached=s.get("all_reached"),
                   contact=s.get("hand", {}).get("contact"), lateness_us=lp.get("lateness_us"),
                   overruns=lp.get("overruns"), cycles=lp.get("cycles"),
                   false_detections=(s.get("contact_detection") or {}).get("false_detections"))
        vis = s.get("hand", {}).get("vision") or {}  # how often vision was lost, and whether perception starved
        row.update(vision_lost=vis.get("lost_count"), frames_processed=vis.get("frames_processed"),
                   frames_received=vis.get("frames_received"), perception_cpu_ms_p50=vis.get("cpu_frame_ms_p50"),
                   perception_wall_ms_p50=vis.get("update_ms_p50"))
        try:  # the plant process's own stalls: a feedback fault with a punctual loop is the boards' side
            plant = json.loads((out / "logs" / "plant-status.json").read_text())
            row.update(plant_stalls=plant.get("plant_stalls"), plant_stall_ms=plant.get("stall_ms"))
        except (OSError, ValueError):
            pass
        row["host_steal_ms"] = round((steal_s() - steal0) * 1e3, 1)
        if keep is not None and row["fault"]:
            dest = keep / f"run{i:02d}"
            subprocess.run(["cp", "-r", str(out), str(dest)], check=False)
        return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--watchdog-ms", type=float, default=50.0)
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    ap.add_argument("--keep-faulted", type=Path, default=None, help="copy the output of faulted runs here")
    ap.add_argument("--scene", default=None, help="the demo's scene (softarm demo --scene); its default if unset")
    a = ap.parse_args()
    if a.keep_faulted is not None:
        a.keep_faulted.mkdir(parents=True, exist_ok=True)
    rows = []
    for i in range(a.runs):
        r = one(i, a.watchdog_ms, a.keep_faulted, a.scene)
        rows.append(r)
        print(f"run {i + 1}/{a.runs}: exit {r['exit_code']} state {r.get('final_state')} reached "
              f"{r.get('all_reached')} contact {r.get('contact')} load {r['load_before']}->{r['load_after']} "
              f"{r.get('reason') or ''}; vision lost {r.get('vision_lost')}, frames "
              f"{r.get('frames_processed')}/{r.get('frames_received')}; plant stalls {r.get('plant_stall_ms')}, "
              f"host steal {r.get('host_steal_ms')} ms",
              flush=True)
    doc = {"watchdog_ms": a.watchdog_ms, "runs": len(rows), "faulted": sum(bool(r.get("fault")) for r in rows),
           "all_reached": sum(bool(r.get("all_reached")) for r in rows), "cpus": os.cpu_count(),
           "runs_without_vision_loss": sum(r.get("vision_lost") == 0 for r in rows),
           "vision_lost_total": sum(int(r.get("vision_lost") or 0) for r in rows),
           "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
           "scene": a.scene,
           "command": f"python benchmarks/demo_runs.py --runs {a.runs} --watchdog-ms {a.watchdog_ms:g}"
                      + (f" --scene {a.scene}" if a.scene else ""),
           "rows": rows}
    print(json.dumps({k: v for k, v in doc.items() if k != "rows"}))
    if a.json is not None:
        a.json.write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
