"""``softarm bench loop [--rate HZ] [--seconds S] [--json [FILE]]``: the service loop in real time.

The controller service runs on wall-clock time against the simulated plant *in another process*
(``--transport``): ``netns`` (root; the default where possible) runs both (and, for the "with subscriber"
runs, a ``softarm monitor --json`` peer) inside a throw-away network namespace on ``udp_multicast``;
``hub`` (the default otherwise) puts them on ``udp_hub`` through a ``softarm sim canhub`` process on
127.0.0.1; ``thread`` runs the plant in a thread of the controller's process on the ``virtual`` bus (one
GIL for both, which costs lateness). Zenoh is ``tcp/127.0.0.1``; the output says which transport ran.
The simulated boards run SCHED_FIFO 70 (``chrt``, below the loop's 80): they stand in for hardware with its
own CPU, and on a loaded 2-core host a starved plant process misses its own watchdog and faults the run.
During each run the arm keeps moving through the demo targets, so every cycle does the full control work.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

WORKER_FLAG = "--worker-status"
PLANT_PRIORITY = 70  # SCHED_FIFO of the simulated-boards process (below the loop's 80)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=float, action="append", default=None, metavar="HZ",
                        help="loop rate (repeatable; default: 500 and 1000)")
    parser.add_argument("--seconds", type=float, default=10.0, metavar="S", help="seconds per run (default 10)")
    parser.add_argument("--json", nargs="?", const="benchmarks/loop.json", default=None, metavar="FILE",
                        help="also write the figures as JSON (default FILE: benchmarks/loop.json)")
    parser.add_argument("--transport", choices=["auto", "netns", "hub", "thread"], default="auto",
                        help="CAN between plant and controller: netns (udp_multicast in a namespace, root), hub "
                             "(udp_hub on 127.0.0.1), thread (plant inside the controller process, virtual bus); "
                             "auto: netns where possible, else hub")
    parser.add_argument("--no-subscriber-runs", action="store_true", help="only the runs without a subscriber")
    parser.add_argument("--perception", action="store_true",
                        help="as the service really runs: perception on (its own process, perception.isolation), "
                             "a simulated camera rendering the plant's truth (the arm where it is, the room as "
                             "static scene, the demo's hand waiting at its start) at camera.rate_hz")
    parser.add_argument(WORKER_FLAG, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--worker-rate", type=float, default=500.0, help=argparse.SUPPRESS)
    parser.add_argument("--worker-thread-plant", action="store_true", help=argparse.SUPPRESS)


def _mover(svc: Any, stop: threading.Event) -> None:
    """Keep the arm busy: the demo targets, one after another, until the run ends. It takes the GIL 20 times a
    second in the loop's process, so it runs as the service's own command gateway does (SCHED_FIFO one below
    the loop): as an ordinary thread it would be the one priority inversion the service itself avoids
    (docs/control.md "GIL"; py-spy showed it holding the GIL in 6 % of the samples)."""
    from controller.service.commands import Command
    from controller.service.rt import helper_priority, quiet_fifo
    from sim.demo.lockstep import DEMO_TARGETS

    quiet_fifo(helper_priority(svc.cfg), "bench mover")

    i = 0
    while not stop.wait(0.05):
        if svc.supervisor.state.value in ("ready", "running") and svc.trajectory.done(svc.stats.last_wake or 0.0):
            svc.submit(Command("move", {"q": list(DEMO_TARGETS[i % len(DEMO_TARGETS)])}))
            i += 1
            stop.wait(1.0)


def _worker(args: argparse.Namespace) -> int:
    """One controller run (inside the namespace, or with the plant in a thread); writes its status JSON."""
    from dataclasses import replace

    from controller.config import load_config, with_overrides
    from controller.service.realtime import run_service

    cfg = load_config(args.config)
    stop_plant = threading.Event()
    plant_th: threading.Thread | None = None
    if args.worker_thread_plant:
        from sim.boards.realtime import run_realtime

        cfg = with_overrides(cfg, bus=replace(cfg.bus, interface="virtual", channel=f"bench-{os.getpid()}"))
        plant_th = threading.Thread(target=run_realtime, args=(cfg,), kwargs={"stop": stop_plant}, daemon=True)
        plant_th.start()
        time.sleep(0.3)
    stop_mover = threading.Event()

    def started(svc: Any) -> None:
        threading.Thread(target=_mover, args=(svc, stop_mover), daemon=True).start()

    status = run_service(cfg, duration=args.seconds, rate_hz=args.worker_rate, on_started=started)
    stop_mover.set()
    stop_plant.set()
    if plant_th is not None:
        plant_th.join(3.0)
    Path(args.worker_status).write_text(json.dumps(status))
    return 0


def _figures(status: dict[str, Any], seconds: float) -> dict[str, Any]:
    lp = status["loop"]
    return {"rate_hz": lp["rate_hz"], "cycles": lp["cycles"], "lateness_us": lp["lateness_us"],
            "compute_us": {k: lp["compute_us"][k] for k in ("p50", "p99", "p999", "max")},
            "period_us": lp["period_us"], "overruns": lp["overruns"], "missed_periods": lp["missed_periods"],
            "overruns_per_min": round(lp["overruns"] / max(seconds, 1e-9) * 60.0, 2),
            "final_state": status["state"], "final_reason": status["reason"],
            "transitions": status.get("transitions", []), "rt": status.get("rt", {}),
            "telemetry": status.get("telemetry", {}),
            "phases_us": lp.get("phases_us", {}), "off_cpu_us": lp.get("off_cpu_us", {}),
            "worst_cycle": lp.get("worst_cycle"), "phase_histograms": lp.get("phase_histograms"),
            "preempted_us": lp.get("preempted_us"), "blocked_us": lp.get("blocked_us"),
            "wake_runqueue_us": lp.get("wake_runqueue_us"), "slow_cycles": lp.get("slow_cycles"),
            "perception": (status.get("vision") or {}).get("perception"), "gc": status.get("gc")}


def _run(transport: str, cfg_path: str, rate: float, seconds: float, subscriber: bool,
         perception: bool = False) -> dict[str, Any]:
    """One run: ``netns`` (plant and controller processes on udp_multicast in a private namespace), ``hub``
    (the same on udp_hub through a ``softarm sim canhub`` process on 127.0.0.1) or ``thread`` (the plant in
    a thread of the controller process on the virtual bus)."""
    from drivers.zenoh_session import free_tcp_port
    from sim.procs.hub import HUB_RT_PRIORITY, await_hub_address, hub_args
    from sim.procs.netns import fifo_prefix, in_netns, multicast_netns, stop_processes

    py = sys.executable
    with contextlib.ExitStack() as stack:
        td = stack.enter_context(tempfile.TemporaryDirectory())
        if transport == "netns":
            ns = stack.enter_context(multicast_netns("softarm-bench"))

            def wrap(argv: list[str]) -> list[str]:
                return in_netns(ns, argv)
        else:
            def wrap(argv: list[str]) -> list[str]:
                return argv
        procs: list[subprocess.Popen[bytes]] = []
        stack.callback(stop_processes, procs)
        bus = "bus:\n  interface: udp_multicast\n  channel: 239.74.163.31\n" if transport == "netns" else ""
        if transport == "hub":
            hub_out = Path(td) / "canhub.out"
            with open(hub_out, "wb") as f:
                procs.append(subprocess.Popen([*fifo_prefix(HUB_RT_PRIORITY), py, *hub_args()], stdout=f,
                                              stderr=subprocess.DEVNULL))
            bus = f"bus:\n  interface: udp_hub\n  channel: \"{await_hub_address(procs[-1], hub_out)}\"\n"
        port = free_tcp_port()
        conf = Path(td) / "bench.yaml"
        base = Path(cfg_path).read_text() if cfg_path else ""
        boards, divider = fit_bus(cfg_path, rate)
        base += boards  # the service's own configuration rule: a bus that carries the rate (divider in figures)
        # the secured path a deployment runs: this run's own identities (controller.service.auth)
        from controller.service.auth import make_credentials

        creds = make_credentials(Path(td) / "zenoh")
        per = f"perception:\n  enabled: {'true' if perception else 'false'}\n"  # on by default
        conf.write_text(base + f"\n{bus}{per}zenoh:\n  listen: [tcp/127.0.0.1:{port}]\n  connect: []\n"
                        f"  config_file: '{creds.controller_file}'\n")
        tport = free_tcp_port() if perception else 0
        while perception and tport == port:
            tport = free_tcp_port()
        if perception:  # the room as configured static scene, as the demo and a deployment write it
            conf.write_text(_rewrite(conf, _perception_keys(conf)))
        conf.write_text(_rewrite(conf, {"flight_recorder.dir": str(Path(td) / "flight")}))  # dumps stay in the tmp
        viewer_conf = Path(td) / "viewer.yaml"
        viewer_conf.write_text(f"zenoh:\n  config_file: '{creds.peer_files['viewer']}'\n")
        status_file = Path(td) / "status.json"
        worker = [py, "-m", "softarm", "bench", "loop", "--config", str(conf), "--seconds", str(seconds),
                  "--worker-rate", str(rate), WORKER_FLAG, str(status_file)]
        if transport == "thread":
            worker.append("--worker-thread-plant")
        else:
            plant = [*fifo_prefix(PLANT_PRIORITY), py, "-m", "softarm", "sim", "plant", "--config", str(conf),
                     "--duration", str(seconds + 6)]
            if perception:  # the camera renders the arm where the plant has it (its truth channel), as in the demo
                plant_conf = Path(td) / "plant.yaml"
                plant_conf.write_text(_rewrite(conf, _peer_keys(str(creds.listener_file))))
                plant = [*fifo_prefix(PLANT_PRIORITY), py, "-m", "sim.demo.node", "plant", "--config",
                         str(plant_conf), "--truth-listen", f"tcp/127.0.0.1:{tport}", "--duration", str(seconds + 6)]
            procs.append(subprocess.Popen(wrap(plant), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
            time.sleep(1.0)
        ctl = subprocess.Popen(wrap(worker), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        procs.append(ctl)
        if perception:  # the camera logs in as the camera role and renders the plant's truth at camera.rate_hz
            cam_conf = Path(td) / "camera.yaml"
            cam_conf.write_text(_rewrite(conf, _peer_keys(str(creds.peer_files["camera"]))))
            procs.append(subprocess.Popen(wrap([py, "-m", "softarm", "camera", "--config", str(cam_conf), "--source",
                                                "sim", "--truth", "--connect", f"tcp/127.0.0.1:{port}",
                                                "--connect", f"tcp/127.0.0.1:{tport}"]),
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        mon = None
        if subscriber:
            time.sleep(1.0 if transport == "thread" else 0.5)
            # into a file, read at the end: a pipe nobody reads during the run fills after ~46 state lines and
            # stalls the subscriber (the earlier runs' "received 46")
            mon_out = stack.enter_context(open(Path(td) / "monitor.jsonl", "wb"))
            mon = subprocess.Popen(wrap([py, "-m", "softarm", "monitor", "--config", str(viewer_conf), "--json",
                                         "--connect",
                                         f"tcp/127.0.0.1:{port}", "--timeout", str(seconds + 2)]),
                                   stdout=mon_out, stderr=subprocess.DEVNULL)
            procs.append(mon)
        steal0 = host_steal_s()
        _, err = ctl.communicate(timeout=seconds + 60)
        steal = host_steal_s() - steal0
        if ctl.returncode != 0:
            raise RuntimeError(f"controller run failed: {err.decode()[-2000:]}")
        received = 0
        if mon is not None:
            mon.wait(timeout=seconds + 10)
            received = sum(1 for line in (Path(td) / "monitor.jsonl").read_bytes().splitlines()
                           if b"telemetry/state" in line)
        status = json.loads(status_file.read_text())
    fig = _figures(status, seconds)
    fig["subscriber_received"] = received if subscriber else None
    fig["pressure_feedback_divider"] = divider
    # time the hypervisor ran something else on this VM's CPUs (all CPUs, over the controller's whole run):
    # a stall no scheduling inside the guest can prevent
    fig["host_steal_ms"] = round(steal * 1e3, 1) if steal == steal else None
    return fig


def _rewrite(conf: Path, keys: dict[str, Any]) -> str:
    """The YAML of ``conf`` with dotted ``keys`` set (``controller.config.with_keys``: validated like a file)."""
    from controller.config import dump_config, load_config, with_keys

    return dump_config(with_keys(load_config(str(conf)), keys))


def _peer_keys(zenoh_file: str) -> dict[str, Any]:
    """Another process of the run (plant, camera): its own identity, listening nowhere (the controller's
    endpoint is the controller's; each peer gets its endpoints on the command line)."""
    return {"zenoh.listen": [], "zenoh.connect": [], "zenoh.config_file": zenoh_file}


def _perception_keys(conf: Path) -> dict[str, Any]:
    """Perception as a deployment runs it: on, the room's table and wall configured as static scene (so the
    tracked bodies are the person, not the furniture) unless the config has its own; the demo's plant (the
    hand and forearm are compliant bodies) at the demo's physics rate."""
    from controller.config import load_config
    from controller.config.schema import to_plain
    from sim.demo.realtime import PHYSICS_HZ
    from sim.scene.shapes import room_static_boxes

    boxes = load_config(str(conf)).perception.static_boxes or room_static_boxes()
    return {"perception.enabled": True, "plant.physics_rate_hz": PHYSICS_HZ, "perception.static_boxes": to_plain(boxes)}


def fit_bus(cfg_path: str, rate: float) -> tuple[str, int]:
    """A ``boards:`` YAML section that lets the bus carry ``rate`` (the valve boards' pressure feedback every
    d-th SYNC, the smallest d that passes ``check-config``'s bus rule; docs/can-protocol.md "Bus load": 1 kHz
    on classic CAN at 1 Mbit/s needs 2) and d; ``""`` when the configuration already fits. At 1 kHz with
    d = 1 the bus is 92 % loaded, the lowest-priority frames starve and valve_j3's watchdog trips: what every
    earlier 1 kHz run of this benchmark measured as "board valve_j3 reports FAULT"."""
    from dataclasses import replace

    import yaml

    from controller.config import load_config
    from controller.config.load import plain_config
    from softarm.commands.check_config import bus_problems

    cfg = load_config(cfg_path or None)
    if not bus_problems(cfg, rate):
        return "", max(v.feedback_divider for v in cfg.boards.valve)
    for d in range(2, 9):
        fixed = replace(cfg, boards=replace(cfg.boards, valve=tuple(
            replace(v, feedback_divider=max(d, v.feedback_divider)) for v in cfg.boards.valve)))
        if not bus_problems(fixed, rate):
            return "\n" + yaml.safe_dump({"boards": plain_config(fixed)["boards"]}, sort_keys=False), d
    raise SystemExit(f"bench loop: no pressure-feedback divider up to 8 lets the bus carry {rate:g} Hz: "
                     + "; ".join(bus_problems(cfg, rate)))


def host_steal_s() -> float:
    """Cumulative steal time of all CPUs (s) from /proc/stat; NaN where there is none."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK") if fields[0] == "cpu" and len(fields) > 8 else math.nan
    except (OSError, ValueError):
        return math.nan


def plot_phase_histograms(runs: list[dict[str, Any]], png: Path) -> bool:
    """One panel per run: the per-phase cycle-time histograms (log-log), the period marked."""
    runs = [r for r in runs if r.get("phase_histograms")]
    if not runs:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(runs), 1, figsize=(9, 3.2 * len(runs)), squeeze=False)
    for ax, r in zip(axes[:, 0], runs, strict=True):
        h = r["phase_histograms"]
        edges = [float(e) for e in h["edges_us"][:-1]]  # 0, 1 .. 1e5 µs (then inf)
        mids = [0.7] + [(a * b) ** 0.5 for a, b in zip(edges[1:-1], edges[2:], strict=True)] + [edges[-1] * 1.3]
        for name, counts in h.items():
            if name == "edges_us":
                continue
            ax.plot(mids, [c if c else float("nan") for c in counts], marker=".", label=name,
                    linestyle="--" if name == "off_cpu" else "-")
        period = 1e6 / r["rate_hz"]
        ax.axvline(period, color="k", linewidth=0.8)
        ax.annotate("period", (period, 1.0), xytext=(3, 3), textcoords="offset points", fontsize=8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("time per cycle (µs); < 1 µs drawn at 0.7, > 100 ms at 130 ms")
        ax.set_ylabel("cycles")
        ax.set_title(f"{r['rate_hz']:g} Hz, subscriber {'yes' if r.get('subscriber') else 'no'}, perception "
                     f"{'on' if r.get('perception_on') else 'off'}: {r['cycles']} cycles, state {r['final_state']}",
                     fontsize=9)
        ax.legend(fontsize=7, ncol=4)
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return True


def null_bus_cycle_us(cycles: int = 5000) -> dict[str, Any]:
    """The loop body's own cost in ``running`` (estimator, supervisor, control, codecs, E2E), without any
    bus transport: a bus whose send is a no-op and whose feedback is injected — the figure a fast
    transport (socketcan) would approach."""
    import can
    import numpy as np

    from controller.config import load_config
    from controller.service.service import ControllerService
    from controller.service.supervisor import State
    from drivers.can.link import EncoderReading, PressureReading

    class NullBus(can.BusABC):
        def __init__(self) -> None:
            super().__init__(channel="null")

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            return None

        def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
            return None, False

    bus = NullBus()
    svc = ControllerService(load_config(), bus)
    link = svc.link
    for b in link.boards.values():
        b.state, b.alive, b.last_seen = 0x05, True, 1e9
    svc.supervisor.state = State.RUNNING
    svc.trajectory.move_to(np.array([0.5, 0.5, 0.5]), 0.0)
    out = np.zeros(cycles)
    for i in range(cycles):
        t = i * 0.001
        link.encoder = EncoderReading((0.1 + 1e-4 * i, 0.2, 0.3), t, 0)
        link.pressure = [PressureReading(2.5, 2.5, t, 0)] * 3
        for b in link.boards.values():
            b.last_seen = t
        t0 = time.perf_counter()
        svc.cycle(t)
        out[i] = time.perf_counter() - t0
    bus.shutdown()
    return {"p50": round(float(np.percentile(out, 50)) * 1e6, 2), "p99": round(float(np.percentile(out, 99)) * 1e6, 2),
            "state": svc.supervisor.state.value}


def run(args: argparse.Namespace) -> int:
    if args.worker_status:
        return _worker(args)
    from sim.procs.netns import netns_problem

    if args.seconds <= 0:
        print(f"softarm bench loop: --seconds {args.seconds}: must be > 0")
        return 2
    rates = args.rate or [500.0, 1000.0]
    transport = args.transport
    if transport == "auto":
        transport = "netns" if netns_problem() is None else "hub"
    elif transport == "netns" and (problem := netns_problem()) is not None:
        print(f"softarm bench loop: --transport netns: {problem}")
        return 2
    mode = {"netns": "separate processes: plant and controller on udp_multicast in a private network namespace, "
                     "Zenoh tcp/127.0.0.1",
            "hub": "separate processes: plant and controller on udp_hub through a softarm sim canhub process on "
                   "127.0.0.1, Zenoh tcp/127.0.0.1",
            "thread": "plant in a thread of the controller process on the virtual bus"}[transport]
    print(f"bench loop: {mode}; {args.seconds:g} s per run", flush=True)
    runs = []
    for rate in rates:
        for sub in (False,) if args.no_subscriber_runs else (False, True):
            fig = _run(transport, args.config or "", rate, args.seconds, sub, args.perception)
            fig["subscriber"] = sub
            fig["perception_on"] = args.perception
            runs.append(fig)
            lat, comp = fig["lateness_us"], fig["compute_us"]
            print(f"  {rate:6g} Hz  subscriber={'yes' if sub else 'no ':3s}  lateness p50/p99/p99.9/max "
                  f"{lat['p50']}/{lat['p99']}/{lat['p999']}/{lat['max']} µs  compute p50/p99 "
                  f"{comp['p50']}/{comp['p99']} µs  overruns {fig['overruns']} ({fig['overruns_per_min']}/min)  "
                  f"state {fig['final_state']} ({fig['final_reason']})  host steal {fig['host_steal_ms']} ms  "
                  f"pressure feedback every {fig['pressure_feedback_divider']} SYNC"
                  + (f"  received {fig['subscriber_received']}" if sub else ""), flush=True)
            ph = fig["phases_us"]
            if ph:
                print("           phases p50/p99 µs: " + "  ".join(f"{k} {v['p50']}/{v['p99']}" for k, v in ph.items())
                      + f"  off-CPU p50/p99/max {fig['off_cpu_us'].get('p50')}/{fig['off_cpu_us'].get('p99')}/"
                        f"{fig['off_cpu_us'].get('max')}", flush=True)
            if fig.get("preempted_us"):
                pr, bl, wk = fig["preempted_us"], fig["blocked_us"], fig["wake_runqueue_us"]
                print(f"           off-CPU split p99/max µs: preempted {pr['p99']}/{pr['max']}  blocked (GIL, "
                      f"system calls, hypervisor) {bl['p99']}/{bl['max']}  runqueue wait at wake-up "
                      f"{wk['p99']}/{wk['max']}", flush=True)
            w = fig.get("worst_cycle")
            if w:
                print(f"           worst cycle #{w['cycle']}: {w['wall_us']} µs (off-CPU {w['off_cpu_us']}, preempted "
                      f"{w.get('preempted_us')}): "
                      + "  ".join(f"{k} {v}" for k, v in w["phases_us"].items()), flush=True)
            sc = fig.get("slow_cycles")
            if sc:
                print(f"           cycles over half a period: {sc['cycles']}, by cause: "
                      + ", ".join(f"{k} {v}" for k, v in sc.items() if k != "cycles"), flush=True)
            if args.perception and fig["perception"]:
                pc = fig["perception"]
                print(f"           perception: {pc.get('frames_processed', 0):.0f} frames mapped, update p50 "
                      f"{pc.get('update_ms_p50', float('nan')):.2f} ms", flush=True)
    null = null_bus_cycle_us()
    print(f"  loop body without bus transport (null bus, running): p50 {null['p50']} µs, p99 {null['p99']} µs")
    doc = {"benchmark": "loop", "mode": mode, "seconds_per_run": args.seconds, "runs": runs,
           "body_without_transport_us": null,
           "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform(),
                       "load_avg_1_5_15": [round(x, 2) for x in os.getloadavg()]},
           "transport": transport,
           "command": "softarm bench loop" + "".join(f" --rate {r:g}" for r in (args.rate or []))
                      + f" --transport {transport} --seconds {args.seconds:g}"
                      + (" --perception" if args.perception else "") + " --json",
           "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
        print(f"bench loop: wrote {args.json}")
        png = Path(args.json).with_suffix(".png")
        if plot_phase_histograms(runs, png):
            print(f"bench loop: wrote {png} (per-phase histograms)")
    return 0
