"""``softarm demo --mode realtime``: the Fig. 12 hand scenario in real time across processes, with a report.

Processes (each ``sys.executable -m ...``, stdout/stderr in ``OUT/logs``):

- ``netns`` (root with ``ip netns``): plant + boards (``sim.demo.node plant``), the controller service
  (``softarm controller``, perception on), the camera driver (``softarm camera --source sim --truth``), the
  monitor (``softarm monitor --json``) and the director (``sim.demo.node director``), all inside a network
  namespace made for the run (CAN over ``udp_multicast`` on its loopback; deleted afterwards, also on
  failure or Ctrl-C).
- ``hub`` (the default; no root needed): the same processes, CAN through ``softarm sim canhub`` — the
  ``udp_hub`` medium (drivers/can/udp_hub.py), one more process bound to ``127.0.0.1`` that forwards every
  frame to every other node.

Zenoh: the controller listens on a free ``tcp/127.0.0.1`` port, everything else connects to it; the plant's
truth channel and the camera listen on their own ports, and all three are announced in the run file
(drivers/zenoh_announce.py) so ``softarm monitor`` / ``record`` / ``foxglove`` attach by themselves. Every peer
authenticates: the run makes its own identities (``controller.service.auth.make_credentials``: random
passwords in a private temporary directory, removed afterwards) and gives each process the role of
docs/security.md — the director is ``operator``, the monitor ``viewer``, the camera ``camera``; the
controller runs the shipped ACL, the plant's truth channel checks the same user/password dictionary. The hand
lives in the plant process; the camera renders from the plant's truth channel (sim/demo/truth.py). The report is
built from what the monitor recorded (controller telemetry + the plant's truth), the controller's final
status and the director's log.
"""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from controller.config import Config, dump_config
from sim.scene.shapes import room_static_boxes

ROOT = Path(__file__).resolve().parents[1]
MULTICAST_GROUP = "239.74.163.43"
PHYSICS_HZ = 1000.0
MAX_VELOCITY = (0.4, 0.4, 0.4)  # rad/s (default 1.0, 1.2, 1.5)
SELF_FILTER_PAD_M = 0.04  # default 0.02
#: the demo runs on whatever PC the README is tried on (no PREEMPT_RT; a VM can stop a vCPU for tens of ms):
#: feedback may be 100 ms old (default 20) and the boards' watchdog waits 100 ms (default 50) before either
#: side calls it a fault. On this 2-vCPU VM 3 of 17 runs at 50 ms faulted (2 of them with other work running),
#: with the plant's and the controller's SCHED_FIFO threads 20-40 ms late at once. The report states both.
FEEDBACK_TIMEOUT_MS = 100.0
WATCHDOG_TIMEOUT_MS = 100.0
GRID = 32  # perception grid as in the lock-step Fig. 12 experiment
READY_WAIT_S = 35.0  # how long the director waits for the controller to be ready (s)


def choose_processes(requested: str) -> tuple[str, str]:
    """``(mode, why)``; ``netns`` only when asked for and possible here (it needs root and ``ip netns``)."""
    if requested == "hub":
        return "hub", "every part its own process; CAN through a udp_hub on 127.0.0.1 (softarm sim canhub), " \
                      "which needs neither root nor multicast"
    if requested != "netns":
        raise ValueError(f"--processes {requested!r}: must be hub or netns")
    from sim.procs.netns import netns_problem

    problem = netns_problem()
    if problem is None:
        try:
            ok = subprocess.run(["ip", "netns", "list"], capture_output=True, timeout=10).returncode == 0
        except (OSError, subprocess.SubprocessError):
            ok = False
        problem = None if ok else "'ip netns' does not work here"
    if problem is not None:
        raise RuntimeError(f"--processes netns: {problem} (the default --processes hub needs neither)")
    return "netns", "every part its own process, CAN over udp_multicast in a namespace made for this run"


def demo_config(cfg: Config, mode: str, listen: str, hub: str = "", scene: str = "avoid",
                watchdog_ms: float | None = None) -> Config:
    """The demo's config: perception on, the hand experiment's C-Force, CF-VST 30-100 %, 1 kHz physics.
    Scene "pin": the C-Force and the yield off (perception stays on: the separation the automatic resume waits
    for).
    ``watchdog_ms``: feedback timeout and board watchdog (default :data:`WATCHDOG_TIMEOUT_MS` for both)."""
    from sim.experiments.hand_scenario import hand_config

    cfg = hand_config(cfg, "md")
    bus = replace(cfg.bus, interface="udp_multicast", channel=MULTICAST_GROUP) if mode == "netns" else \
        replace(cfg.bus, interface="udp_hub", channel=hub)
    # 1 kHz physics (the default 2 kHz with a compliant hand and forearm costs more than real time on 2 cores)
    # Slower moves than the defaults keep the arm's motion during the camera's 60 ms latency small against
    # the self-filter pad (the worker filters at the capture-time q; see docs/experiments.md).
    ctl = replace(cfg.control, max_velocity_radps=MAX_VELOCITY, max_accel_radps2=(2.0, 2.0, 2.0))
    # the table and wall are configured static scene (what a deployment writes into its YAML), so the
    # separation the monitor and plots show is to the hand and forearm, not to the table
    per = replace(cfg.perception, enabled=True, grid=GRID, self_filter_pad_m=SELF_FILTER_PAD_M,
                  static_boxes=room_static_boxes())
    boards = replace(cfg.boards, feedback_timeout_ms=watchdog_ms or FEEDBACK_TIMEOUT_MS,
                     watchdog_timeout_ms=watchdog_ms or WATCHDOG_TIMEOUT_MS)
    plant = replace(cfg.plant, physics_rate_hz=PHYSICS_HZ)
    # The contact observer is on (the configured default). It used to be off here: across processes its residual
    # reached 7.3 Nm on joint 1 in free motion, because the simulated encoder board sampled the plant as of its
    # last physics step (and a backlog of SYNCs after a stall all at one instant), not at the SYNC; fixed in
    # sim/boards/realtime.py, plus the observer's bridging of feedback gaps and the detector's multi-sample
    # confirmation against the bus jitter that remains (docs/safety.md, "In real time").
    safety = cfg.safety
    if scene == "pin":  # the arm must drive into the standing hand: no avoidance, no yield to the hand either
        cfg = replace(cfg, cforce=replace(cfg.cforce, method="none"))
        safety = replace(safety, yield_to_bodies=False)
    return replace(cfg, bus=bus, boards=boards, control=ctl, plant=plant, perception=per, safety=safety,
                   stiffness=replace(cfg.stiffness, policy="cf_vst", min_pct=30.0, max_pct=100.0),
                   zenoh=replace(cfg.zenoh, listen=(listen,), connect=()))


class Procs:
    """The processes this run started; stopped by pid (SIGTERM, as systemd would, then SIGKILL), always.
    Not SIGINT: a shell starts background jobs with SIGINT ignored, and their children inherit that."""

    def __init__(self, logs: Path, wrap: Callable[[list[str]], list[str]], cwd: Path | None = None) -> None:
        self.logs, self.wrap = logs, wrap
        self.cwd = cwd or ROOT  # the run's own directory: whatever a process writes relative stays in the run
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(self, name: str, argv: list[str], stdout: Path | None = None,
              prefix: list[str] | None = None) -> subprocess.Popen[bytes]:
        out = open(stdout or self.logs / f"{name}.out", "wb")  # noqa: SIM115 - closed with the process
        err = open(self.logs / f"{name}.err", "wb")  # noqa: SIM115
        p = subprocess.Popen(self.wrap([*(prefix or []), sys.executable, *argv]), cwd=self.cwd, stdout=out, stderr=err)
        out.close()
        err.close()
        self.procs[name] = p
        return p

    def stop(self, name: str, timeout: float = 5.0) -> int | None:
        from sim.procs.netns import stop_processes

        p = self.procs.get(name)
        if p is None:
            return None
        stop_processes([p], timeout)
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(5.0)  # after a SIGKILL: reap it for its exit code
        return p.returncode


@contextlib.contextmanager
def _namespace(mode: str) -> Iterator[Callable[[list[str]], list[str]]]:
    if mode != "netns":
        yield lambda argv: argv
        return
    from sim.procs.netns import in_netns, multicast_netns

    with multicast_netns("softarm-demo") as ns:
        yield lambda argv: in_netns(ns, argv)


def run_realtime_demo(base: Config, out: Path, *, processes: str = "hub",
                      progress: Callable[[str], None] = print, camera_kill_s: float | None = None,
                      scene: str = "avoid", watchdog_ms: float | None = None) -> dict[str, Any]:
    """``camera_kill_s``: the camera process is stopped (SIGTERM) this long after the director starts the
    scenario, and the controller's vision-lost fallback takes over (docs/supervisor.md); the report says
    what it did. ``scene``: ``sim.demo.node.SCENES`` ("pin": the hand pinned, detection and release)."""
    import tempfile

    from controller.service.auth import make_credentials
    from drivers.zenoh_announce import withdraw
    from drivers.zenoh_session import free_tcp_port
    from sim.demo.node import PLANT_RT_PRIORITY, SCENES, timeline
    from sim.procs.hub import HUB_RT_PRIORITY, await_hub_address, hub_args
    from sim.procs.netns import fifo_prefix
    from sim.runners.vision_lockstep import build_index

    t_wall = time.monotonic()
    out = out.resolve()  # the processes run in it: every path handed to them must not depend on the cwd
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    mode, why = choose_processes(processes)
    progress(f"demo: real-time mode '{mode}': {why}")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"  # the controller listens here
    tep = ep
    while tep == ep:
        tep = f"tcp/127.0.0.1:{free_tcp_port()}"  # the plant's truth channel listens here
    cep = tep
    while cep in (ep, tep):
        cep = f"tcp/127.0.0.1:{free_tcp_port()}"  # the camera listens here too: viewers get its frames directly
    eps = ["--connect", ep, "--connect", tep]
    ctl_conf, plant_conf = out / "demo-controller.yaml", out / "demo-plant.yaml"
    role_conf = {r: out / f"demo-{r}.yaml" for r in ("operator", "viewer", "camera")}
    (out / "demo-clients.yaml").unlink(missing_ok=True)  # one shared client config before per-role identities
    status_file, plant_file = logs / "controller-status.json", logs / "plant-status.json"
    director_file, telemetry_file, hub_file = logs / "director.json", out / "telemetry.jsonl", logs / "canhub.out"
    for f in (status_file, plant_file, director_file, telemetry_file, hub_file):
        f.unlink(missing_ok=True)
    if scene not in SCENES:
        raise RuntimeError(f"--scene {scene}: must be one of {', '.join(SCENES)}")
    safety = timeline(scene)[1] + READY_WAIT_S + 5.0
    rcs: dict[str, int | None] = {}
    pids: dict[str, int] = {}
    director_rc: int | None = None
    interrupted = False
    killed_mono: float | None = None
    run_path: Path | None = None
    creds = make_credentials(Path(tempfile.mkdtemp(prefix="softarm-demo-")))
    with contextlib.ExitStack() as cleanup, _namespace(mode) as wrap:
        cleanup.callback(shutil.rmtree, creds.directory, True)
        procs = Procs(logs, wrap, cwd=out)
        try:
            hub = ""
            if mode == "hub":
                procs.start("canhub", hub_args(), prefix=fifo_prefix(HUB_RT_PRIORITY))
                hub = await_hub_address(procs.procs["canhub"], hub_file)
            cfg = demo_config(base, mode, ep, hub, scene, watchdog_ms)
            cfg = replace(cfg, zenoh=replace(cfg.zenoh, config_file=str(creds.controller_file)))
            # a fault's flight-recorder dump belongs to this run, not to the directory the demo was started in
            cfg = replace(cfg, flight_recorder=replace(cfg.flight_recorder, dir=str(out / "flight")))
            ctl_conf.write_text(dump_config(cfg))
            plant_conf.write_text(dump_config(replace(cfg, zenoh=replace(cfg.zenoh, config_file=str(
                creds.listener_file)))))
            camera_listen = _listening_peer(creds, "camera")
            for role, path in role_conf.items():
                path.write_text(dump_config(replace(cfg, zenoh=replace(
                    cfg.zenoh, listen=(), connect=(ep, tep),
                    config_file=str(camera_listen if role == "camera" else creds.peer_files[role])))))
            t_idx = time.monotonic()
            build_index(cfg)  # the controller's perception loads it from the cache (built here once, with a message)
            progress(f"demo: arm depth index for the perception grid {cfg.perception.grid}^3 ready "
                     f"({time.monotonic() - t_idx:.1f} s)")
            procs.start("controller", ["-m", "softarm", "controller", "--config", str(ctl_conf),
                                       "--duration", str(safety), "--status-json", str(status_file)])
            procs.start("plant", ["-m", "sim.demo.node", "plant", "--config", str(plant_conf), "--truth-listen",
                                  tep, "--duration", str(safety), "--status-json", str(plant_file),
                                  "--scene", scene],
                        prefix=fifo_prefix(PLANT_RT_PRIORITY))
            procs.start("monitor", ["-m", "softarm", "monitor", "--config", str(role_conf["viewer"]), "--json",
                                    *eps,
                                    "--timeout", str(safety)], stdout=telemetry_file)
            procs.start("camera", ["-m", "softarm", "camera", "--config", str(role_conf["camera"]), "--source",
                                   "sim",
                                   "--truth", *eps, "--listen", cep])
            progress(f"demo: started {', '.join(f'{n} (pid {p.pid})' for n, p in procs.procs.items())}; "
                     f"Zenoh: controller {ep}, plant truth {tep}, camera {cep}"
                     + (f"; CAN hub udp {hub}" if hub else "")
                     + "; every peer logs in with this run's own credentials (operator, viewer, camera)")
            # Zenoh peers do not forward for each other: a viewer connects to every publisher it wants
            run_path = _announce(cfg.zenoh.robot, [ep, tep, cep], out, progress,
                                 viewer=(role_conf["viewer"], creds.peer_files["viewer"]))
            # the director waits this long for the controller to be ready (index load, JIT warm-up, the boards
            # found): 20 s was too short on a loaded 2-core host; the others' safety stop leaves 40 s for it
            d = procs.start("director", ["-m", "sim.demo.node", "director", "--config", str(role_conf["operator"]),
                                         *eps,
                                         "--duration", str(READY_WAIT_S), "--out", str(director_file),
                                         "--scene", scene])
            t_next = time.monotonic() + 2.0
            t_kill: float | None = None  # the kill timer starts when the director has started the scenario
            while d.poll() is None:
                if camera_kill_s is not None and t_kill is None and _scenario_started(logs / "director.out"):
                    t_kill = time.monotonic() + camera_kill_s
                if t_kill is not None and killed_mono is None and time.monotonic() >= t_kill:
                    killed_mono = time.monotonic()
                    rcs["camera"] = procs.stop("camera")
                    progress(f"demo: camera killed {camera_kill_s} s into the scenario (exit code {rcs['camera']})")
                if time.monotonic() > t_wall + safety + 20:
                    progress("demo: the director overran; stopping")
                    break
                dead = [n for n, p in procs.procs.items() if p.poll() is not None and n != "director"
                        and not (n == "camera" and killed_mono is not None)]
                if dead:
                    progress(f"demo: {', '.join(dead)} exited early; stopping (see {logs})")
                    break
                if time.monotonic() >= t_next:
                    t_next += 2.0
                    progress(f"demo: running ... {_telemetry_lines(telemetry_file)} telemetry messages so far")
                time.sleep(0.1)
            director_rc = d.poll()
        except KeyboardInterrupt:
            interrupted = True
            progress("demo: interrupted; stopping every process")
        finally:
            if run_path is not None:
                withdraw(run_path)
            # the controller before its sensors: stopping the camera first made every run end "vision lost"
            for name in ("director", "controller", "camera", "plant", "monitor", "canhub"):
                if name in procs.procs and not (name == "camera" and killed_mono is not None):
                    rcs[name] = procs.stop(name)
            pids = {n: p.pid for n, p in procs.procs.items()}
    progress(f"demo: all processes stopped (exit codes {rcs}); building the report")
    if interrupted:
        raise KeyboardInterrupt
    from sim.demo.report import build_report

    return build_report(out, cfg, mode=mode, why=why, rcs=rcs, pids=pids, director_rc=director_rc,
                        wall_s=time.monotonic() - t_wall, camera_killed_mono=killed_mono, scene=scene)


def _scenario_started(path: Path) -> bool:
    """The director has printed that the plant started the scenario (its t = 0)."""
    try:
        return "scenario started" in path.read_text(errors="replace")
    except OSError:
        return False


def _telemetry_lines(path: Path) -> int:
    try:
        with open(path, "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return 0


def _announce(robot: str, endpoints: list[str], out: Path, progress: Callable[[str], None],
              viewer: tuple[Path, Path]) -> Path | None:
    """Write the run file that lets ``softarm monitor`` / ``record`` / ``foxglove`` find this run by
    themselves (with the run's viewer identity: the controller admits no anonymous peer), and print the
    lines to paste where the run file is not seen (another user, a container)."""
    from drivers.zenoh_announce import announce

    viewer_conf, viewer_creds = viewer
    try:
        path: Path | None = announce(robot, "demo", endpoints, out=str(out), client_config=str(viewer_conf),
                                     zenoh_config_file=str(viewer_creds))
        found = f"they find this run by themselves through {path}"
    except OSError as exc:
        path, found = None, f"no run file ({exc})"
    eps = f"--config {viewer_conf} " + " ".join(f"--connect {e}" for e in endpoints)
    progress(f"demo: attach from another terminal while it runs ({found}):\n"
             f"  softarm monitor {eps}\n  softarm record --out run.mcap {eps}\n  softarm foxglove {eps}")
    return path


def _listening_peer(creds: Any, role: str) -> Path:
    """``role``'s identity plus the run's user dictionary: the camera also listens (viewers take its depth
    frames directly, since Zenoh peers do not forward for each other) and must authenticate who connects."""
    import json
    import os

    doc = json.loads(creds.peer_files[role].read_text())
    doc["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(creds.dictionary_file)
    path = creds.directory / f"peer-{role}-listening.json5"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        json.dump(doc, f)
    return path
