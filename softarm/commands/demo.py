"""``softarm demo [--out DIR]``: the whole simulated system, a report and plots.

Default: the Fig. 12 hand scenario in real time, every part its own process (plant + boards, CAN hub,
controller with perception, camera driver, monitor, director). ``--mode lockstep``: five targets with
plant and controller in one process on simulated time (no camera), the quick check of the loop alone.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo-out", metavar="DIR", help="output directory (default demo-out)")
    parser.add_argument("--mode", choices=["realtime", "lockstep"], default="realtime",
                        help="realtime (default): the Fig. 12 hand scenario in real time across processes (plant, "
                             "CAN hub, camera, controller, monitor); lockstep: five targets, plant + controller in "
                             "one process on simulated time paced to the wall clock")
    parser.add_argument("--processes", choices=["hub", "netns"], default="hub",
                        help="realtime: hub (default: CAN through 'softarm sim canhub' on 127.0.0.1, no root "
                             "needed) or netns (root: CAN over udp_multicast in a network namespace made for the "
                             "run)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="lockstep: simulated-time budget; targets that do not fit are skipped (default: all)")
    parser.add_argument("--camera-kill", type=float, default=None, metavar="S",
                        help="realtime: stop the camera process S s into the scenario (the controller's "
                             "vision-lost fallback takes over; the report says what it did)")
    parser.add_argument("--scene", choices=["avoid", "pin"], default="avoid",
                        help="realtime: avoid (default: the camera-fed C-Force keeps the arm off the hand) or pin "
                             "(the C-Force off: the arm drives into the hand standing in its path, the contact "
                             "observer detects it, the reaction lets go, the task resumes once the hand is gone)")
    parser.add_argument("--watchdog-ms", type=float, default=None, metavar="MS",
                        help="realtime: the controller's feedback timeout and the boards' command watchdog, both "
                             "in ms (default 100; the service's own defaults are 20 and 50; docs/supervisor.md)")
    parser.add_argument("--fast", action="store_true",
                        help="lockstep: do not pace to the wall clock (faster; loop lateness then means nothing)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from controller.config import load_config
    from sim.demo.lockstep import run_demo

    if args.duration is not None and args.duration <= 0:
        print(f"softarm demo: --duration {args.duration}: must be > 0 seconds")
        return 2
    cfg = load_config(args.config)
    out = Path(args.out)
    if args.camera_kill is not None and (args.mode != "realtime" or args.camera_kill < 0):
        print(f"softarm demo: --camera-kill {args.camera_kill}: needs --mode realtime and S >= 0 seconds")
        return 2
    if args.scene != "avoid" and args.mode != "realtime":
        print(f"softarm demo: --scene {args.scene}: needs --mode realtime")
        return 2
    if args.watchdog_ms is not None and (args.mode != "realtime" or not 5.0 <= args.watchdog_ms <= 1000.0):
        print(f"softarm demo: --watchdog-ms {args.watchdog_ms}: needs --mode realtime and 5..1000 ms")
        return 2
    if args.mode == "realtime" and (args.fast or args.duration is not None):
        print("softarm demo: --fast and --duration apply to --mode lockstep; the real-time demo runs its "
              "scenario's fixed timeline")
        return 2
    if args.mode == "realtime":
        from sim.demo.realtime import run_realtime_demo

        try:
            r = run_realtime_demo(cfg, out, processes=args.processes, camera_kill_s=args.camera_kill,
                                  scene=args.scene, watchdog_ms=args.watchdog_ms)
        except RuntimeError as e:
            print(f"softarm demo: {e}")
            return 2
        h = r["hand"]
        print(f"demo: {r['mode']}: {len(r['targets'])} targets, all reached: {r['all_reached']}; hand min clearance "
              f"{h['min_clearance_m']} m, contact {h['contact']}, peak {h['peak_force_n']:.1f} N, ISO ok "
              f"{h['within_iso']}; telemetry {r['telemetry']['received_state']} state samples; wrote "
              f"{out}/summary.json, {out}/report.md and plots in {r['wall_time_s']} s")
        cd = r.get("contact_detection") or {}
        if cd.get("enabled"):
            print(f"demo: contact detection: {cd['detections']} detection(s), {cd['false_detections']} without a "
                  f"touch; residual max {(cd.get('residual') or {}).get('max_nm')} Nm"
                  + (f"; first touch {cd['first_touch_s']} s, detected after {cd['detection_delay_ms']} ms, "
                     f"resumed at {cd['resumed_s']} s" if cd.get("first_detection_s") is not None else ""))
        ck = r.get("camera_kill")
        if ck:
            print(f"demo: camera killed at {ck['killed_at_s']} s, vision lost at {ck['vision_lost_at_s']} s, fallback "
                  f"{ck['fallback_modes']}, hold {ck['hold_reasons']}")
        # with the camera killed the arm holds (targets after the kill are not reached): success is no contact
        ok = (not r["hand"]["contact"]) if ck else r["all_reached"]
        if args.scene == "pin":  # the pinning is the point: success is detect, stay within ISO, resume, reach
            ok = ok and cd.get("first_detection_s") is not None and r["hand"]["within_iso"]
        return 0 if ok and r["director"]["ok"] else 1
    s = run_demo(cfg, out, duration=args.duration, paced=not args.fast)
    lp = s["loop"]
    print(f"demo: {len(s['targets'])} targets, all reached: {s['all_reached']}; loop {lp['rate_hz']:g} Hz lateness "
          f"p99 {lp['lateness_us']['p99']} µs, {lp['overruns']} overruns; telemetry received "
          f"{s['telemetry']['received_state']}/{s['telemetry']['published']}; wrote {out}/summary.json, "
          f"{out}/report.md and plots in {s['wall_time_s']} s")
    return 0 if s["all_reached"] else 1
