"""Cost of FlightRecorder.record() per loop cycle (it runs in the real-time loop at 500 Hz-1 kHz).

Run: /tmp/venv/bin/python benchmarks/flight_recorder.py  -> benchmarks/flight_recorder.json
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from controller.service.flight_recorder import FlightRecorder


def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        fr = FlightRecorder(d, 1000.0, pre_s=5.0, post_s=2.0)
        v = np.array([0.1, 0.2, 0.3])
        n = 50_000
        samples = np.empty(n)
        for k in range(n):
            t0 = time.perf_counter()
            fr.record(k * 1e-3, 3, v, v, v, v, v, v, v, v, v, v)
            samples[k] = time.perf_counter() - t0
    us = samples * 1e6
    out = {"calls": n, "record_us": {"p50": round(float(np.percentile(us, 50)), 2),
                                     "p99": round(float(np.percentile(us, 99)), 2),
                                     "max": round(float(us.max()), 2)},
           "ring_capacity_samples": fr.capacity, "ring_bytes": int(sum(
               a.nbytes for a in (fr.index, fr.t, fr.state, *fr.vec.values(), *fr.pair.values())))}
    Path(__file__).with_name("flight_recorder.json").write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
