"""``softarm monitor [--json] [--count N] [--connect EP]``: live telemetry of a running controller.

A separate Zenoh peer (never the controller's process): subscribes to ``softarm/<robot>/telemetry/*``,
``cmd/reply`` and the C-obstacle picture (``perception/occupancy``) and either redraws a terminal view
(~10 Hz: joints, F_R, min distance, occupied/occluded cells, vision-stale and stall flags, and the picture as
a q1-q2 projection) or, with ``--json``, prints one JSON object per received message (the payload of
docs/telemetry.md plus ``"key"``; a picture as its header and cell counts) — handy for scripts and tests.
"""

from __future__ import annotations

import argparse
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="one JSON object per line instead of the live view")
    parser.add_argument("--count", type=int, default=None, metavar="N", help="stop after N messages")
    parser.add_argument("--connect", action="append", default=None, metavar="EP",
                        help="Zenoh endpoint of the controller (default: zenoh.connect of the config)")
    parser.add_argument("--robot", default=None, help="robot name (default: zenoh.robot of the config)")
    parser.add_argument("--timeout", type=float, default=None, metavar="S",
                        help="give up after S seconds (exit 1 if nothing arrived)")


def _vision(state: dict[str, Any]) -> str:
    """'ok', or what the vision-lost fallback does (docs/supervisor.md)."""
    if not state.get("vision_stale"):
        return "ok"
    return f"LOST (fallback {state.get('fallback')}, map grown {_n(state.get('fallback_growth_m'), '.2f', ' m')})"


def _fmt(v: list[float] | None, w: int = 8, nd: int = 3) -> str:
    return " ".join(f"{x:+{w}.{nd}f}" for x in v) if v else "-"


def _n(v: Any, fmt: str, unit: str = "") -> str:
    return "-" if v is None else f"{v:{fmt}}{unit}"


def picture_summary(buf: bytes) -> dict[str, Any]:
    """A picture payload as JSON-able facts (header, cell counts, the q1-q2 projection as strings)."""
    from controller.perception.picture import decode_picture

    pic = decode_picture(buf)
    occ, occl = pic.slices(axis=2) if pic.occupied.ndim == 3 else (pic.occupied, pic.occluded)
    rows = []
    for i in range(occ.shape[0] - 1, -1, -1):  # q1 upwards, q2 to the right
        rows.append("".join("#" if occ[i, j] else ("." if occl[i, j] else " ") for j in range(occ.shape[1])))
    return {"seq": pic.seq, "stamp": pic.stamp, "min_distance_m": pic.min_distance_m, "grid": list(pic.occupied.shape),
            "occupied_cells": int(pic.occupied.sum()), "occluded_cells": int(pic.occluded.sum()), "rows": rows}


def render(state: dict[str, Any] | None, loop: dict[str, Any] | None, reply: dict[str, Any] | None,
           counts: dict[str, int], picture: dict[str, Any] | None = None) -> str:
    lines = ["softarm monitor — Ctrl-C to quit", ""]
    if state is None:
        lines.append("waiting for telemetry ...")
    else:
        lines += [
            f"t {state['t']:10.3f} s   seq {state['seq']:7d}   state {state['state'].upper()}"
            + (f"   ({state['reason']})" if state.get("reason") else ""),
            f"policy {state['policy']}   C-Force {state['cforce']}   saturated joints 0b{state['saturated']:03b}",
            "",
            f"{'':14s}{'joint 1':>9s}{'joint 2':>9s}{'joint 3':>9s}",
            f"{'q (rad)':14s}{_fmt(state['q'])}",
            f"{'q_ref (rad)':14s}{_fmt(state['q_ref'])}",
            f"{'target (rad)':14s}{_fmt(state['q_target'])}",
            f"{'qd (rad/s)':14s}{_fmt(state['qd'])}",
            f"{'tau_C (Nm)':14s}{_fmt(state['tau_c'])}",
            f"{'F_R (Nm)':14s}{_fmt(state['f_r'])}",
            f"{'tau (Nm)':14s}{_fmt(state['tau'])}",
            f"{'p_ag cmd/meas':14s}{_fmt(state['p_cmd_ag'])}  /{_fmt(state['p_meas_ag'])} bar",
            f"{'p_ant cmd/meas':14s}{_fmt(state['p_cmd_ant'])}  /{_fmt(state['p_meas_ant'])} bar",
            f"{'P_t (bar)':14s}{_fmt(state['pt'])}",
            f"{'stiffness %':14s}{_fmt(state['stiffness_pct'], nd=1)}",
            "",
            f"perception: min distance {_n(state.get('min_distance_m'), '.3f', ' m')}   occupied "
            f"{_n(state.get('occupied_cells'), 'd')}   occluded {_n(state.get('occluded_cells'), 'd')} cells   "
            f"frame age {_n(state.get('cobstacle_age_s'), '.3f', ' s')}   update "
            f"{_n(state.get('perception_update_ms'), '.2f', ' ms')}   capture->snapshot "
            f"{_n(state.get('perception_e2e_ms'), '.1f', ' ms')}",
            f"bodies: {_n(state.get('bodies'), 'd')}   separation {_n(state.get('separation_m'), '.3f', ' m')}   "
            f"approach {_n(state.get('approach_mps'), '+.2f', ' m/s')}   nearest link "
            f"{_n(state.get('nearest_link'), 'd')}   static {_n(state.get('static_distance_m'), '.3f', ' m')}",
            f"vision {_vision(state)}   hold {state.get('hold') or 'no'}   speed x"
            f"{_n(state.get('speed_scale'), 'g')}   stall {state.get('stall') or 'no'}",
        ]
    if picture is not None:
        lines += ["", f"C-obstacle picture seq {picture['seq']} grid {picture['grid']} (q1 up, q2 right; "
                      f"# occupied, . occluded): {picture['occupied_cells']} occupied, "
                      f"{picture['occluded_cells']} occluded"]
        lines += ["  |" + r + "|" for r in picture["rows"]]
    if loop is not None:
        lat, comp = loop["lateness_us"], loop["compute_us"]
        lines += ["", f"loop {loop['rate_hz']:g} Hz  cycles {loop['cycles']}  lateness p50/p99/p99.9/max "
                      f"{lat['p50']}/{lat['p99']}/{lat['p999']}/{lat['max']} µs  compute p50/p99 "
                      f"{comp['p50']}/{comp['p99']} µs  overruns {loop['overruns']}  telemetry dropped "
                      f"{loop.get('telemetry_dropped', 0)}"]
    if reply is not None:
        lines += ["", f"last command reply: {reply.get('op')} ok={reply.get('ok')} {reply.get('reason') or ''}"]
    lines += ["", f"received: {counts['state']} state, {counts['loop']} loop, {counts['reply']} replies, "
                  f"{counts.get('picture', 0)} pictures"]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import contextlib
    import json
    import queue
    import sys
    import time

    from controller.config import load_config
    from controller.perception.picture import picture_key
    from controller.service.telemetry import keys
    from drivers.zenoh_session import open_session

    cfg = load_config(args.config)
    robot = args.robot or cfg.zenoh.robot
    k = keys(robot)
    connect = args.connect if args.connect is not None else list(cfg.zenoh.connect)
    # the operator's zenoh config (credentials, TLS) applies to the monitor too; endpoints stay explicit
    session = open_session(mode="peer", connect=connect, config_file=cfg.zenoh.config_file or None)
    inbox: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=10000)

    def on_sample(sample: Any) -> None:
        with contextlib.suppress(queue.Full):  # a slow terminal drops, never blocks Zenoh
            inbox.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))

    pic_key = picture_key(robot)
    subs = [session.declare_subscriber(f"softarm/{robot}/telemetry/*", on_sample),
            session.declare_subscriber(k["reply"], on_sample),
            session.declare_subscriber(pic_key, on_sample)]
    counts = {"state": 0, "loop": 0, "reply": 0, "picture": 0}
    last: dict[str, dict[str, Any] | None] = {"state": None, "loop": None, "reply": None, "picture": None}
    printed = 0
    t_end = time.monotonic() + args.timeout if args.timeout else None
    next_draw = 0.0
    tty = sys.stdout.isatty() and not args.json
    try:
        while args.count is None or printed < args.count:
            if t_end is not None and time.monotonic() > t_end:
                break
            try:
                key, payload = inbox.get(timeout=0.1)
            except queue.Empty:
                key = ""
            if key:
                kind = "reply" if key.endswith("cmd/reply") else key.rsplit("/", 1)[-1]
                try:
                    if key == pic_key:
                        kind = "picture"
                        doc = picture_summary(payload)
                        if args.json:
                            doc.pop("rows")
                    else:
                        doc = json.loads(payload)
                except Exception:  # noqa: BLE001 - a malformed payload is skipped, never fatal
                    continue
                if kind in counts:
                    counts[kind] += 1
                    last[kind] = doc
                printed += 1
                if args.json:
                    print(json.dumps({"key": key, **doc}), flush=True)
            now = time.monotonic()
            if not args.json and now >= next_draw:
                next_draw = now + 0.1
                view = render(last["state"], last["loop"], last["reply"], counts, last["picture"])
                sys.stdout.write(("\x1b[H\x1b[2J" if tty else "\n") + view + "\n")
                sys.stdout.flush()
    except KeyboardInterrupt:
        pass
    finally:
        for s in subs:
            s.undeclare()
        session.close()
    return 0 if printed else 1
