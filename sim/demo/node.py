"""The demo's own processes (``python -m sim.demo.node ROLE --config FILE ...``), started by sim/demo/realtime.py.

- ``plant``: the simulated boards + plant in real time (``run_realtime``) with the hand of the demo scenario
  and the truth channel (sim/demo/truth.py); the arm starts where the scenario starts.
- ``director``: the scenario's timeline over Zenoh: waits for the controller, starts the scenario clock,
  sends the moves at their times (plus one out-of-limit move to show the refusal), writes what happened.

SIGTERM/SIGINT stop ``plant`` cleanly (boards stopped, sessions closed, status written).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

#: the demo scenario: the slow (0.5 m/s) hand of Fig. 12 walks into the arm's path and waits there while the
#: arm starts its move; it leaves, the arm completes the move, then goes back to where it started
RETURN_AT_S = 7.5
PLANT_RT_PRIORITY = 70
#: substeps split in 2 near/in contact (default 5): at 5 the plant costs more than real time in a contact
CONTACT_REFINE = 2
END_AT_S = 12.0
#: the scenes of ``softarm demo --scene``: "avoid" (default) the camera-fed C-Force keeps the arm off the hand;
#: "pin": the same hand stands in the arm's path for 3 s with the avoidance off (a hand the camera does not
#: see in time), the arm drives into it and pins it: the contact observer detects it, the reaction lets go
#: (retract, hold, float while still pressed), the task resumes once the hand has gone
SCENES = ("avoid", "pin")
#: per scene: (return move at, end at) in scenario seconds; the pin scene's reaction and resume (1 s after the
#: hand has gone) need the extra time
TIMELINE = {"avoid": (RETURN_AT_S, END_AT_S), "pin": (11.0, 15.0)}


def scenario(scene: str = "avoid") -> Any:
    from dataclasses import replace

    from sim.experiments.hand import CASES

    if scene not in SCENES:
        raise ValueError(f"scene {scene!r}: must be one of {', '.join(SCENES)}")
    sc = CASES["slow"]
    # the hand stands on the first third of the arm's sweep (at link 3 when q_1 ~ 0.1 rad): the arm gets there ~1.5 s
    # after the move starts, while the hand still dwells
    return replace(sc, hand_from=(0.75, 0.6), hand_to=(-0.05, 0.6), dwell_s=3.0) if scene == "pin" else sc


def timeline(scene: str = "avoid") -> tuple[float, float]:
    """(the return move's time, the end) in scenario seconds."""
    return TIMELINE[scene]


def _stop_on_signals(stop: threading.Event) -> None:
    def on_signal(_signum: int, _frame: Any) -> None:
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)


def _plant_kwargs(cfg: Any, truth_listen: list[str], scene: str = "avoid") -> dict[str, Any]:
    from sim.demo.truth import truth_setup
    from sim.plant.arm import SoftArmPlant

    sc = scenario(scene)
    return {"plant_factory": lambda c: SoftArmPlant(c, record_history=False, q0=sc.q_a,
                                                               contact_refine=CONTACT_REFINE),
            "setup": truth_setup(cfg.zenoh.robot, sc, truth_listen, publish_hz=4.0 * cfg.camera.rate_hz,
                                 config_file=cfg.zenoh.config_file)}


def run_plant(cfg: Any, args: argparse.Namespace) -> int:
    from sim.boards.realtime import run_realtime

    stop = threading.Event()
    _stop_on_signals(stop)
    sys.setswitchinterval(2e-4)  # the board thread gets the GIL back from the physics within a fraction of a ms
    s = run_realtime(cfg, duration=args.duration, stop=stop, **_plant_kwargs(cfg, args.truth_listen, args.scene))
    doc = {"wall_s": round(s.wall_s, 3), "plant_time_s": round(s.plant_time_s, 3), "plant_steps": s.plant_steps,
           "plant_stalls": s.plant_stalls, "stall_ms": sorted(s.stall_ms, reverse=True),
           "frames_handled": s.frames_handled, "board_counters": s.board_counters, "gc": s.gc}
    print(f"sim plant: {json.dumps(doc)}", flush=True)
    if args.status_json:
        Path(args.status_json).write_text(json.dumps(doc, indent=2))
    return 0


def _query(session: Any, key: str, payload: dict[str, Any] | str, timeout: float = 3.0) -> dict[str, Any]:
    body = payload if isinstance(payload, str) else json.dumps(payload)
    for reply in session.get(key, payload=body.encode(), timeout=timeout):
        if reply.ok is not None:
            return dict(json.loads(reply.ok.payload.to_bytes()))
    return {"ok": False, "reason": "no reply"}


def run_director(cfg: Any, args: argparse.Namespace) -> int:
    from controller.service.telemetry import keys
    from drivers.zenoh_session import open_session
    from sim.demo.truth import start_key

    sc = scenario(args.scene)
    return_at, end_at = timeline(args.scene)
    k = keys(cfg.zenoh.robot)
    session = open_session(connect=list(args.connect), config_file=cfg.zenoh.config_file or None)
    last: dict[str, Any] = {}
    lock = threading.Lock()

    def on_state(sample: Any) -> None:
        try:
            doc = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with lock:
            last.update(doc)

    sub = session.declare_subscriber(k["state"], on_state)
    log: dict[str, Any] = {"commands": [], "events": []}
    ok = False
    try:
        t_end = time.monotonic() + args.duration
        while time.monotonic() < t_end:  # the controller up, its boards found
            with lock:
                st = last.get("state")
            if st in ("ready", "running"):
                break
            time.sleep(0.05)
        else:  # run the timeline anyway: the refusals (with the controller's reason) go into the report
            log["error"] = f"controller not ready within {args.duration:g} s (last state {last.get('state')})"
            print(f"director: {log['error']}; running the timeline anyway", flush=True)
        log["events"].append({"what": "controller up", "t_mono": time.monotonic(), "state": st})
        print(f"director: controller {st}", flush=True)

        def send(op: str, payload: dict[str, Any] | str) -> dict[str, Any]:
            rep = _query(session, f"{k['cmd']}/{op}", payload)
            log["commands"].append({"op": op, "payload": payload, "reply": rep, "t_mono": time.monotonic()})
            return rep

        bad = send("move", {"q": [0.0, 1.7, 0.0], "id": "demo-bad"})
        print(f"director: out-of-limit move refused: ok={bad.get('ok')} {bad.get('reason')}", flush=True)
        send("move", {"q": list(sc.q_a), "id": "demo-hold"})
        time.sleep(0.5)
        start = _query(session, start_key(cfg.zenoh.robot), "{}")
        if not start.get("ok"):
            log["error"] = f"the plant's truth channel did not start the scenario: {start}"
            return 1
        t0 = float(start["t0_mono"])
        log["t0_mono"] = t0
        print("director: scenario started (the hand walks in at 0.5 m/s)", flush=True)
        plan = [(sc.t_move_s, "move", {"q": list(sc.q_b), "id": "demo-1"}),
                (return_at, "move", {"q": list(sc.q_a), "id": "demo-2"})]
        for at, op, payload in plan:
            time.sleep(max(0.0, t0 + at - time.monotonic()))
            rep = send(op, payload)
            print(f"director: t = {time.monotonic() - t0:.2f} s {op} {payload['q']}: ok={rep.get('ok')}",
                  flush=True)
        time.sleep(max(0.0, t0 + end_at - time.monotonic()))
        log["t_end_mono"] = time.monotonic()
        ok = True
        return 0
    finally:
        log["ok"] = ok
        Path(args.out).write_text(json.dumps(log, indent=2))
        sub.undeclare()
        session.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.demo.node")
    p.add_argument("role", choices=["plant", "director"])
    p.add_argument("--config", required=True)
    p.add_argument("--connect", action="append", default=[], help="director: Zenoh endpoint to connect to")
    p.add_argument("--truth-listen", action="append", default=[], help="plant: the truth channel's endpoint")
    p.add_argument("--duration", type=float, default=60.0, help="safety stop (s)")
    p.add_argument("--status-json", default=None)
    p.add_argument("--out", default="director.json")
    p.add_argument("--scene", choices=SCENES, default="avoid")
    args = p.parse_args(argv)
    from controller.config import load_config

    cfg = load_config(args.config)
    role = {"plant": run_plant, "director": run_director}[args.role]
    return role(cfg, args)


if __name__ == "__main__":
    sys.exit(main())
