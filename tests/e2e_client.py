"""The separate Zenoh peer of tests/test_e2e_realtime.py (run inside the test's network namespace).

Subscribes to the controller's telemetry, waits for ``ready``, sends a ``move`` as a query, follows the
telemetry until the arm is at the target, and prints one JSON line with what it saw.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.zenoh_session import open_session  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--robot", default="arm1")
    ap.add_argument("--target", default="[0.4, -0.3, 0.25]")
    ap.add_argument("--timeout", type=float, default=20.0)
    a = ap.parse_args()
    target = json.loads(a.target)
    root = f"softarm/{a.robot}"
    session = open_session(connect=[a.connect])
    lock = threading.Lock()
    seen: dict[str, Any] = {"n": 0, "last": None, "states": set()}

    def on_state(sample: Any) -> None:
        doc = json.loads(sample.payload.to_bytes())
        with lock:
            seen["n"] += 1
            seen["last"] = doc
            seen["states"].add(doc["state"])

    sub = session.declare_subscriber(f"{root}/telemetry/state", on_state)
    out: dict[str, Any] = {"reply": None, "reached": False}
    t_end = time.monotonic() + a.timeout
    while time.monotonic() < t_end:
        with lock:
            last = seen["last"]
        if last is not None and last["state"] == "ready":
            break
        time.sleep(0.05)
    bad: dict[str, Any] = {}
    for r in session.get(f"{root}/cmd/move", payload=b'{"q": [0, 0, 9]}', timeout=3.0):
        if r.ok is not None:
            bad = json.loads(r.ok.payload.to_bytes())
    out["bad_reply"] = bad
    for r in session.get(f"{root}/cmd/move", payload=json.dumps({"q": target, "id": "e2e"}).encode(), timeout=3.0):
        if r.ok is not None:
            out["reply"] = json.loads(r.ok.payload.to_bytes())
    t_cmd = time.monotonic()
    while time.monotonic() < t_end:
        with lock:
            last = seen["last"]
        if last is not None and max(abs(x - y) for x, y in zip(last["q"], target, strict=True)) < 0.02 \
                and last["state"] == "running":
            out["reached"] = True
            out["reach_time_s"] = round(time.monotonic() - t_cmd, 3)
            break
        time.sleep(0.02)
    with lock:
        out.update(received=seen["n"], states=sorted(seen["states"]),
                   final_q=seen["last"]["q"] if seen["last"] else None)
    sub.undeclare()
    session.close()
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
