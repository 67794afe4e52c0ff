"""A Zenoh peer inside the fault test's network namespace, driven over stdin/stdout (one JSON line each way).

Subscribes to the controller's ``telemetry/state`` and ``telemetry/loop`` and keeps every state sample;
the test (outside the namespace) asks it to ``get``/``put`` on any key (fault injection, commands, status,
garbage) and to wait for a telemetry condition. ``--sleep-ms`` makes the state callback sleep: a stalled
subscriber.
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

KEEP = ("seq", "cycle", "t", "state", "reason", "overruns", "p_cmd_ag", "p_cmd_ant", "q", "lateness_us",
        "vision_stale")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", action="append", required=True)
    ap.add_argument("--robot", default="arm1")
    ap.add_argument("--sleep-ms", type=float, default=0.0)
    a = ap.parse_args()
    root = f"softarm/{a.robot}"
    session = open_session(connect=a.connect)
    lock = threading.Lock()
    samples: list[dict[str, Any]] = []
    loops: list[dict[str, Any]] = []
    cond = threading.Condition(lock)

    def on_state(sample: Any) -> None:
        doc = json.loads(sample.payload.to_bytes())
        with cond:
            samples.append({k: doc.get(k) for k in KEEP})
            cond.notify_all()
        if a.sleep_ms > 0:
            time.sleep(a.sleep_ms / 1000.0)

    def on_loop(sample: Any) -> None:
        doc = json.loads(sample.payload.to_bytes())
        with lock:
            loops.append(doc)

    subs = [session.declare_subscriber(f"{root}/telemetry/state", on_state),
            session.declare_subscriber(f"{root}/telemetry/loop", on_loop)]

    def match(s: dict[str, Any], pred: dict[str, Any]) -> bool:
        for k, v in pred.items():
            if k == "state_in":
                if s["state"] not in v:
                    return False
            elif k == "reason":
                if v not in (s["reason"] or ""):
                    return False
            elif s.get(k) != v:
                return False
        return True

    def handle(req: dict[str, Any]) -> dict[str, Any]:
        op = req["op"]
        if op == "get":
            payload = bytes.fromhex(req["hex"]) if "hex" in req else (
                req["payload"].encode() if req.get("payload") is not None else None)
            out = []
            for r in session.get(req["key"], payload=payload, timeout=req.get("get_timeout", 3.0)):
                if r.ok is not None:
                    raw = r.ok.payload.to_bytes()
                    try:
                        out.append(json.loads(raw))
                    except ValueError:
                        out.append(raw.decode("utf-8", "replace"))
            return {"replies": out}
        if op == "put":
            for h in req["hex_list"] if "hex_list" in req else [req["hex"]]:
                session.put(req["key"], bytes.fromhex(h))
                time.sleep(req.get("interval_s", 0.0))
            return {"ok": True}
        if op == "wait":
            pred, after, t_end = req.get("pred", {}), req.get("after_seq", -1), time.monotonic() + req["wait_s"]
            with cond:
                while True:
                    for s in samples:
                        if s["seq"] > after and match(s, pred):
                            return {"found": True, "sample": s}
                    left = t_end - time.monotonic()
                    if left <= 0:
                        return {"found": False, "sample": samples[-1] if samples else None}
                    cond.wait(min(left, 0.1))
        if op == "since":
            with lock:
                return {"samples": [s for s in samples if s["seq"] > req.get("seq", -1)],
                        "loop": loops[-1] if loops else None, "n": len(samples)}
        if op == "count":
            with lock:
                return {"n": len(samples), "last": samples[-1] if samples else None, "loops": len(loops)}
        return {"error": f"unknown op {op!r}"}

    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        if not line.strip():
            continue
        req = json.loads(line)
        if req.get("op") == "quit":
            break
        try:
            out = handle(req)
        except Exception as exc:  # noqa: BLE001 - report to the test, keep serving
            out = {"error": repr(exc)}
        print(json.dumps(out), flush=True)
    for s in subs:
        s.undeclare()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
