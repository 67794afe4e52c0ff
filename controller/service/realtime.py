"""Running the service in real time: bus, Zenoh, the loop thread (SCHED_FIFO where permitted), shutdown.

The loop runs in its own thread so the main thread can wait for signals; Zenoh callbacks and the telemetry
publisher run on their own threads. Python's GIL switch interval is lowered (to a quarter period) so a
busy non-RT thread hands the GIL back to the loop within a fraction of a period instead of 5 ms.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from controller.config import Config
from controller.safety.fallback_grower import FallbackGrower
from controller.service.clock import WallClock
from controller.service.flight_recorder import FlightRecorder, ServiceTap
from controller.service.gc_watch import GcWatch
from controller.service.internal_peer import InternalPeer, NoInternalLogin, internal_peer
from controller.service.loop import FixedRateLoop
from controller.service.rt import (
    RtReport,
    current_policy,
    helper_priority,
    prepare_thread,
    quiet_fifo,
    restore_policy,
    restore_thread,
)
from controller.service.service import ControllerService
from controller.service.systemd_hooks import SystemdHooks
from drivers.can import open_bus

log = logging.getLogger(__name__)


def _internal_login(cfg: Config, own_session: bool) -> tuple[InternalPeer | None, set[str]]:
    """The per-run logins of the helper processes that will run (``perception`` when ``perception.isolation:
    process``, ``gateway`` when ``zenoh.gateway: process``) and which ones; (None, {}) when none runs as a
    process (a caller's own Zenoh session — tests — has endpoints the config does not name; mutual TLS has
    no per-run login): then each runs as a thread of this process."""
    roles = []
    if cfg.perception.enabled and cfg.perception.isolation == "process":
        roles.append("perception")
    if cfg.zenoh.gateway == "process":
        roles.append("gateway")
    if not roles:
        return None, set()
    if not own_session:
        log.info("%s: the caller's Zenoh session is not described by the config: thread(s) of this process",
                 " and ".join(roles))
        return None, set()
    try:
        return internal_peer(cfg.zenoh.config_file, tuple(roles)), set(roles)
    except NoInternalLogin as exc:
        log.warning("%s", exc)
        return None, set()


def _start_perception(cfg: Config, svc: ControllerService, session: Any, telemetry: bool,
                      login: InternalPeer | None) -> Any:  # login None: a thread
    """The perception worker of a running service, started: in its own process (``perception.isolation:
    process``, the default: the loop's process never sees a depth frame; ``login`` says how it dials the
    controller's session) or as a thread beside the loop (``login`` None)."""
    log.info("perception: loading the arm depth index (grid %d^3; built and cached on first use)", cfg.perception.grid)
    worker: Any
    if login is not None:
        from controller.perception.process import PerceptionProcess
        from controller.perception.shm import q_history_for

        svc.q_history = q_history_for(svc.rate_hz, svc.arm.n, shared=True)
        prio = helper_priority(cfg)
        worker = PerceptionProcess(cfg, lambda snap: svc.cforce.prepare(snap), svc.q_history,  # cforce may be swapped
                                   publish_picture=telemetry, zenoh_config_file=login.child_config_file,
                                   thread_setup=(lambda: quiet_fifo(prio, "perception receiver")) if prio else None)
        where = "its own process"
    else:
        from controller.perception.vision import service_worker

        worker = service_worker(cfg, svc, session, publish_picture=telemetry)
        where = "a thread of the loop's process"
    log.info("perception: kernels ready in %.1f s in %s (compiled on a fresh install, cached after)",
             worker.warm_up(), where)
    svc.perception = worker
    worker.start()
    log.info("perception: subscribed to %s", worker.key)
    return worker


def run_service(cfg: Config, *, duration: float | None = None, rate_hz: float | None = None,
                bus: Any = None, session: Any = None, telemetry: bool = True,
                on_started: Callable[[ControllerService], None] | None = None,
                stop: threading.Event | None = None) -> dict[str, Any]:
    """Run until ``duration`` elapses, ``stop`` is set, or SIGINT/SIGTERM; returns the final status.

    With ``perception.enabled`` the perception worker (controller.perception.vision.PreparingWorker) subscribes to the
    camera's depth key, self-filters at ``svc.joint_state()``, prepares each snapshot for the C-Force on its
    own thread and is plugged in as ``svc.perception``; the occupancy picture goes out at
    ``perception.monitor_rate_hz`` when telemetry is on."""
    from controller.service.remote import RemoteInterface
    from drivers.zenoh_session import open_session

    if session is None and (telemetry or cfg.perception.enabled):  # before anything is opened
        from controller.service.auth import require_secure

        found = require_secure(cfg)  # refuses (ConfigError) unless peers are authenticated, or the dev switch
        log.info("zenoh: %s", found)
    own_bus = bus is None
    if bus is None:
        bus = open_bus(cfg.bus.interface, cfg.bus.channel, cfg.bus.bitrate, fd=cfg.bus.fd)
    vision = cfg.perception.enabled
    cforce = None
    if vision:  # the configured C-Force with K_S normalised to the perception grid (built before the loop)
        from controller.cforce import make_cforce

        cforce = make_cforce(cfg.cforce, cells_per_axis=cfg.perception.grid)
    svc = ControllerService(cfg, bus, rate_hz=rate_hz, cforce=cforce)
    svc.sync_clock = time.monotonic  # the loop's clock (WallClock): SYNC stamped when it is sent
    grower_prio = helper_priority(cfg)
    # vision lost: the remembered map grown (and the C-Force prepared on it) one regrow ahead, off the loop thread

    def grower_setup() -> None:
        quiet_fifo(grower_prio, "fallback grower")

    svc.fallback.grower = FallbackGrower(prepare=lambda snap: svc.cforce.prepare(snap),
                                         thread_setup=grower_setup).start()
    if cfg.flight_recorder.enabled:
        svc.flight = ServiceTap(FlightRecorder.from_config(cfg.flight_recorder, svc.rate_hz, svc.arm.n), svc)
    hooks = SystemdHooks()  # READY / STATUS / WATCHDOG / STOPPING; a no-op outside systemd
    own_session = session is None and (telemetry or vision)
    login, helpers = _internal_login(cfg, own_session)
    if own_session:
        z = cfg.zenoh
        from drivers.camera.wire import frame_size

        # no message over 4 MiB (or twice the largest depth frame) is reassembled at all (Zenoh default: 1 GiB)
        rx_max = max(4 << 20, 2 * max(frame_size(c.width, c.height) for c in cfg.cameras))
        extra: dict[str, Any] = {"transport/link/rx/max_message_size": rx_max}
        if login is not None:
            extra.update(login.session_extra)
        session = open_session(mode=z.mode, listen=z.listen, connect=z.connect, config_file=z.config_file or None,
                               extra=extra)
    worker: Any = None
    if vision:
        worker = _start_perception(cfg, svc, session, telemetry, login if "perception" in helpers else None)
    pub_prio = helper_priority(cfg)
    gateway = None
    if session is not None and login is not None and "gateway" in helpers:
        from controller.service.gateway import GatewayProcess

        gateway = GatewayProcess(svc, zenoh_config_file=login.config_for("gateway"),
                                 thread_setup=(lambda: quiet_fifo(pub_prio, "gateway receiver")) if pub_prio else None)
        try:
            log.info("commands: the gateway process serves cmd/* and status (ready in %.1f s)", gateway.start())
        except RuntimeError as exc:  # the same validation runs on a thread of this process instead
            log.error("commands: %s; serving them on a thread of the loop's process", exc)
            gateway.stop()
            gateway = None
    remote = RemoteInterface(svc, session, publisher_rt_priority=pub_prio,
                             gateway=gateway) if session is not None else None
    loop = FixedRateLoop(svc.cycle, WallClock(cfg.loop.spin_us * 1e-6), svc.rate_hz, svc.stats)
    stop = stop or threading.Event()
    rt_box: list[RtReport] = []
    old_switch = sys.getswitchinterval()
    sys.setswitchinterval(max(1e-4, min(old_switch, 0.25 / svc.rate_hz)))

    gcw = GcWatch()

    def body() -> None:
        rt_box.append(prepare_thread(cfg.loop.rt_priority, cfg.loop.lock_memory, cpus=cfg.loop.cpu_affinity))
        gcw.loop_ident = threading.get_ident()
        gcw.install()  # after prepare_thread's own gc.collect(): only the collections while the loop runs count
        try:
            loop.run(duration=duration)
        finally:
            svc.stop_bus()  # here, right after the last cycle: no watchdog can trip in between
            restore_thread()

    def on_signal(signum: int, _frame: Any) -> None:
        log.info("signal %d: stopping", signum)
        loop.stop()  # the loop thread ends after its current cycle and stops the boards itself
        stop.set()

    old_handlers = []
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers.append((sig, signal.signal(sig, on_signal)))
    th = threading.Thread(target=body, name="softarm-loop", daemon=True)
    t0 = time.monotonic()
    main_policy = current_policy()
    th.start()
    if on_started is not None:
        on_started(svc)
    if pub_prio > 0:  # after on_started: threads started from here on would inherit the policy
        quiet_fifo(pub_prio, "service main")  # it takes the GIL every 0.1 s below (systemd ticks, stop flag)
    try:
        while th.is_alive():
            hooks.tick_service(svc)
            if stop.wait(0.1):
                loop.stop()
                hooks.stopping()
                break
        th.join(timeout=5.0)
    finally:
        if not stop.is_set():
            hooks.stopping()
        # leave the valves at their safe pressures and the boards stopped (done by the loop thread unless it
        # never ran or is stuck)
        svc.stop_bus()
        restore_policy(main_policy)
        sys.setswitchinterval(old_switch)
        for sig, h in old_handlers:
            signal.signal(sig, h)
        if worker is not None:
            worker.stop()
            svc.q_history.close()
        if svc.fallback.grower is not None:
            svc.fallback.grower.stop()
        if gateway is not None:
            gateway.stop()
        if login is not None:
            login.close()
        if svc.flight is not None:
            svc.flight.recorder.close()
        status = svc.status()
        status["wall_s"] = round(time.monotonic() - t0, 3)
        status["rt"] = rt_box[0].as_dict() if rt_box else {}
        status["gc"] = gcw.as_dict()
        gcw.remove()
        if gateway is not None:
            status["gateway"] = gateway.stats()
        if remote is not None:
            status["telemetry"]["published"] = remote.publisher.published
            remote.close()
        if own_session and session is not None:
            session.close()
        if own_bus:
            bus.shutdown()
    return status
