"""How many telemetry/state messages per second softarm record's writer sustains (JSON check, NaN
rewrite, zstd chunks, 1 s flushes), and the bytes per message on disk.

Run: /tmp/venv/bin/python benchmarks/record_mcap.py  -> benchmarks/record_mcap.json
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from controller.service.telemetry import StateSample, encode_state
from softarm.clients.recorder import McapRecorder


def main() -> None:
    z = np.zeros(3)
    n = 20_000
    payloads = [encode_state(StateSample(
        seq=i, t=i * 0.002, cycle=i, state="running", reason="", q=z + i * 1e-4, qd=z + 0.1, q_ref=z, q_target=z,
        tau_c=z, f_r=z, tau=z, tau_achieved=z, p_cmd_ag=z + 2.0, p_cmd_ant=z + 2.0,
        p_meas_ag=np.array([math.nan, 2.0, 2.0]), p_meas_ant=z + 2.0, pt=z + 4.0, stiffness_pct=z + 50.0,
        saturated=0, policy="max", cforce="none", cobstacle_age_s=math.nan, lateness_us=3.0, compute_us=120.0,
        overruns=0)) for i in range(n)]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.mcap"
        rec = McapRecorder(path)
        t0 = time.perf_counter()
        for i, p in enumerate(payloads):
            rec.write("softarm/arm1/telemetry/state", p, log_time_ns=i * 2_000_000)
        rec.close()
        dt = time.perf_counter() - t0
        size = path.stat().st_size
    out = {"messages": n, "payload_bytes_mean": round(sum(map(len, payloads)) / n, 1),
           "messages_per_s": round(n / dt), "us_per_message": round(dt / n * 1e6, 2),
           "file_bytes_per_message": round(size / n, 1), "note": "payloads contain NaN (rewritten as null)"}
    Path(__file__).with_name("record_mcap.json").write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
