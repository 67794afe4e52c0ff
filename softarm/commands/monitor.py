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
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object per received message instead of the live view")
    parser.add_argument("--count", type=int, default=None, metavar="N",
                        help="stop after showing N updates (live view: N redraws with new data; --json: N lines)")
    parser.add_argument("--connect", action="append", default=None, metavar="EP",
                        help="Zenoh endpoint of the controller, repeatable (default: what a running demo or "
                             "controller announced on this host, else zenoh.connect of the config)")
    parser.add_argument("--robot", default=None, help="robot name in the keys (default: zenoh.robot of the config)")
    parser.add_argument("--timeout", type=float, default=None, metavar="S",
                        help="stop after S seconds (exit 1, with the reason, if nothing arrived)")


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


#: state fields the view shows in its own lines; any other scalar field is listed under "also"
_SHOWN = {"v", "key", "seq", "t", "cycle", "state", "reason", "q", "qd", "q_ref", "q_target", "tau_c", "f_r", "tau",
          "tau_achieved", "saturated", "p_cmd_ag", "p_cmd_ant", "p_meas_ag", "p_meas_ant", "pt", "stiffness_pct",
          "policy", "cforce", "cobstacle_age_s", "lateness_us", "compute_us", "overruns", "vision_stale",
          "speed_scale", "stall", "min_distance_m", "occupied_cells", "occluded_cells", "perception_update_ms",
          "perception_e2e_ms", "hold", "fallback", "fallback_growth_m", "bodies", "separation_m", "approach_mps",
          "nearest_link", "static_distance_m", "scene"}


def _extra_fields(state: dict[str, Any]) -> str:
    """Fields this view does not know (added by newer controllers), so they are seen rather than hidden."""
    parts = []
    for k, v in state.items():
        if k in _SHOWN or isinstance(v, (dict, list)) and len(str(v)) > 60:
            continue
        if isinstance(v, float):
            parts.append(f"{k} {v:.4g}")
        elif isinstance(v, list):
            parts.append(f"{k} [{_fmt(v, 0)}]" if all(isinstance(x, (int, float)) for x in v) else f"{k} {v}")
        else:
            parts.append(f"{k} {v}")
    return "   ".join(parts)


def _vec(state: dict[str, Any], key: str) -> list[float] | None:
    v = state.get(key)
    if not isinstance(v, list):
        return None
    return [float("nan") if x is None else float(x) for x in v if isinstance(x, (int, float)) or x is None]


def render(state: dict[str, Any] | None, loop: dict[str, Any] | None, reply: dict[str, Any] | None,
           counts: dict[str, int], picture: dict[str, Any] | None = None, *, header: str = "",
           truth: dict[str, Any] | None = None) -> str:
    """The live view as text; fields missing from an (older or newer) payload show as ``-``."""
    lines = ["softarm monitor — Ctrl-C to quit"] + ([header] if header else []) + [""]
    if state is None:
        lines.append("waiting for telemetry ...")
    else:
        g = state.get
        sat = g("saturated")
        lines += [
            f"t {_n(g('t'), '10.3f')} s   seq {_n(g('seq'), '7d')}   state {str(g('state', '-')).upper()}"
            + (f"   ({g('reason')})" if g("reason") else ""),
            f"policy {g('policy', '-')}   C-Force {g('cforce', '-')}   saturated joints "
            + (f"0b{sat:03b}" if isinstance(sat, int) else "-"),
            "",
            f"{'':14s}{'joint 1':>9s}{'joint 2':>9s}{'joint 3':>9s}",
            f"{'q (rad)':14s}{_fmt(_vec(state, 'q'))}",
            f"{'q_ref (rad)':14s}{_fmt(_vec(state, 'q_ref'))}",
            f"{'target (rad)':14s}{_fmt(_vec(state, 'q_target'))}",
            f"{'qd (rad/s)':14s}{_fmt(_vec(state, 'qd'))}",
            f"{'tau_C (Nm)':14s}{_fmt(_vec(state, 'tau_c'))}",
            f"{'F_R (Nm)':14s}{_fmt(_vec(state, 'f_r'))}",
            f"{'tau (Nm)':14s}{_fmt(_vec(state, 'tau'))}",
            f"{'p_ag cmd/meas':14s}{_fmt(_vec(state, 'p_cmd_ag'))}  /{_fmt(_vec(state, 'p_meas_ag'))} bar",
            f"{'p_ant cmd/meas':14s}{_fmt(_vec(state, 'p_cmd_ant'))}  /{_fmt(_vec(state, 'p_meas_ant'))} bar",
            f"{'P_t (bar)':14s}{_fmt(_vec(state, 'pt'))}",
            f"{'stiffness %':14s}{_fmt(_vec(state, 'stiffness_pct'), nd=1)}",
            "",
            f"perception: min distance {_n(state.get('min_distance_m'), '.3f', ' m')}   occupied "
            f"{_n(state.get('occupied_cells'), 'd')}   occluded {_n(state.get('occluded_cells'), 'd')} cells   "
            f"frame age {_n(state.get('cobstacle_age_s'), '.3f', ' s')}   update "
            f"{_n(state.get('perception_update_ms'), '.2f', ' ms')}   capture->snapshot "
            f"{_n(state.get('perception_e2e_ms'), '.1f', ' ms')}",
            f"bodies: {_n(state.get('bodies'), 'd')}   separation {_n(state.get('separation_m'), '.3f', ' m')}   "
            f"approach {_n(state.get('approach_mps'), '+.2f', ' m/s')}   nearest link "
            f"{_n(state.get('nearest_link'), 'd')}   static {_n(state.get('static_distance_m'), '.3f', ' m')}   "
            f"scene {state.get('scene') or 'ok'}",
            f"vision {_vision(state)}   hold {state.get('hold') or 'no'}   speed x"
            f"{_n(state.get('speed_scale'), 'g')}   stall {state.get('stall') or 'no'}",
        ]
        extra = _extra_fields(state)
        if extra:
            lines.append(f"also: {extra}")
    if truth is not None:
        lines += ["", f"simulation truth: clearance {_n(truth.get('clearance_m'), '.3f', ' m')}   peak contact "
                      + "  ".join(f"{k} {v:.1f} N" for k, v in (truth.get("force_peak_n") or {}).items()
                                  if isinstance(v, (int, float)))]
    if picture is not None:
        lines += ["", f"C-obstacle picture seq {picture['seq']} grid {picture['grid']} (q1 up, q2 right; "
                      f"# occupied, . occluded): {picture['occupied_cells']} occupied, "
                      f"{picture['occluded_cells']} occluded"]
        lines += ["  |" + r + "|" for r in picture["rows"]]
    if loop is not None:
        lat, comp = loop.get("lateness_us") or {}, loop.get("compute_us") or {}
        lines += ["", f"loop {_n(loop.get('rate_hz'), 'g')} Hz  cycles {loop.get('cycles', '-')}  lateness "
                      f"p50/p99/p99.9/max {lat.get('p50', '-')}/{lat.get('p99', '-')}/{lat.get('p999', '-')}/"
                      f"{lat.get('max', '-')} µs  compute p50/p99 {comp.get('p50', '-')}/{comp.get('p99', '-')} µs  "
                      f"overruns {loop.get('overruns', '-')}  telemetry dropped {loop.get('telemetry_dropped', 0)}"]
    if reply is not None:
        lines += ["", f"last command reply: {reply.get('op')} ok={reply.get('ok')} {reply.get('reason') or ''}"]
    lines += ["", f"received: {counts.get('state', 0)} state, {counts.get('loop', 0)} loop, "
                  f"{counts.get('reply', 0)} replies, {counts.get('picture', 0)} pictures"
                  + (f", {counts['sim_truth']} truth" if counts.get("sim_truth") else "")]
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
    from softarm.clients.attach import resolve, silence_hint

    if args.count is not None and args.count < 1:
        print(f"softarm monitor: --count {args.count}: must be at least 1", file=sys.stderr)
        return 2
    if args.timeout is not None and args.timeout <= 0:
        print(f"softarm monitor: --timeout {args.timeout}: must be > 0 seconds", file=sys.stderr)
        return 2
    cfg = load_config(args.config)
    robot = args.robot or cfg.zenoh.robot
    k = keys(robot)
    att = resolve(args.connect, args.config, cfg)
    header = att.line("monitor")
    print(header, file=sys.stderr, flush=True)  # stderr: --json's stdout stays one object per line
    # the operator's zenoh config (credentials, TLS) applies to the monitor too; endpoints stay explicit
    session = open_session(mode="peer", connect=list(att.endpoints), config_file=att.zenoh_config(cfg))
    inbox: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=10000)

    def on_sample(sample: Any) -> None:
        with contextlib.suppress(queue.Full):  # a slow terminal drops, never blocks Zenoh
            inbox.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))

    pic_key = picture_key(robot)
    subs = [session.declare_subscriber(f"softarm/{robot}/telemetry/*", on_sample),
            session.declare_subscriber(k["reply"], on_sample),
            session.declare_subscriber(pic_key, on_sample)]
    counts = {"state": 0, "loop": 0, "reply": 0, "picture": 0, "sim_truth": 0}
    last: dict[str, dict[str, Any] | None] = {"state": None, "loop": None, "reply": None, "picture": None,
                                              "sim_truth": None}
    received = shown = 0  # messages taken in / updates shown (the lines of --json, the redraws of the view)
    fresh = False  # the live view has data it has not drawn yet
    t0 = time.monotonic()
    t_end = t0 + args.timeout if args.timeout else None
    next_draw = next_hint = 0.0
    hint = ""
    tty = sys.stdout.isatty() and not args.json
    rc = 0

    def draw() -> None:
        nonlocal shown, fresh
        view = render(last["state"], last["loop"], last["reply"], counts, last["picture"],
                      header=header + (f"\n{hint}" if hint and not received else ""), truth=last["sim_truth"])
        sys.stdout.write(("\x1b[H\x1b[2J" if tty else "\n") + view + "\n")
        sys.stdout.flush()
        if fresh:
            shown += 1
        fresh = False

    try:
        while args.count is None or shown < args.count:
            now = time.monotonic()
            if t_end is not None and now > t_end:
                if not received:
                    print(f"monitor: --timeout {args.timeout:g} s: {silence_hint(att, robot, now - t0)}",
                          file=sys.stderr, flush=True)
                    rc = 1
                else:
                    print(f"monitor: --timeout {args.timeout:g} s reached; {shown} updates shown",
                          file=sys.stderr, flush=True)
                break
            if not received and now - t0 >= 5.0 and now >= next_hint:
                next_hint = now + 10.0
                hint = f"monitor: {silence_hint(att, robot, now - t0)}"
                print(hint, file=sys.stderr, flush=True)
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
                        if not isinstance(doc, dict):
                            continue
                except Exception:  # noqa: BLE001 - a malformed payload is skipped, never fatal
                    continue
                received += 1
                if kind in counts:
                    counts[kind] += 1
                    last[kind] = doc
                if args.json:
                    print(json.dumps({"key": key, **doc}), flush=True)
                    shown += 1
                elif kind != "sim_truth":  # an update of the controller's view (a demo's truth alone is not)
                    fresh = True
            now = time.monotonic()
            if not args.json and (now >= next_draw or (fresh and args.count is not None
                                                         and shown + 1 >= args.count)):
                next_draw = now + 0.1
                draw()
    except KeyboardInterrupt:
        pass
    finally:
        for s in subs:
            with contextlib.suppress(Exception):
                s.undeclare()
        session.close()
    if not args.json and fresh:
        draw()  # what arrived since the last redraw is shown before exiting
    if not received and rc == 0:
        print(f"monitor: {silence_hint(att, robot, time.monotonic() - t0)}", file=sys.stderr, flush=True)
        rc = 1
    return rc
