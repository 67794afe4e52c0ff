"""The perception worker: newest depth frame in, newest C-obstacle snapshot out, beside the RT loop.

A thread (the heavy parts are numba/OpenCV kernels that release nothing the loop needs, and measured
update times are a few ms) that keeps only the newest frame — a one-slot ring, filled by the Zenoh
callback — computes the snapshot and publishes it by reference swap. The loop calls :meth:`latest`
(no lock, no copy) and :meth:`vision_stale`; :meth:`stats` is for telemetry.

Why a callback filling one slot rather than ``RingChannel(1).recv()`` on this thread: a blocked
``recv()`` keeps the subscriber borrowed, so ``stop()`` could not undeclare it ("Already borrowed").
The callback does exactly what a ring of one does (overwrite, count the overwritten frame) and lets the
worker wait on an event with a timeout.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.config import Config
from controller.config.perception import CameraConfig
from controller.perception.bodies_msg import bodies_key, body_stats, encode_bodies
from controller.perception.cobstacle import CObstacleSnapshot
from controller.perception.mapper import CObstacleMapper
from controller.perception.picture import encode_picture, picture_key
from controller.perception.pose_monitor import PoseMonitor
from controller.perception.precompute import ArmDepthIndex, geometry_from_config, load_or_build
from drivers.camera.admission import FrameAdmission
from drivers.camera.wire import DepthFrame, FrameDecoder, depth_key

log = logging.getLogger(__name__)
QSource = Callable[[], NDArray[np.float64] | None]
QAtSource = Callable[[float], NDArray[np.float64] | None]
CPU_STAGES = ("frame", "map", "eq2", "bodies", "distance", "pose", "other")
"""Thread-CPU figures per frame in :meth:`PerceptionWorker.stats` (``cpu_<stage>_ms_p50``): the whole of
:meth:`PerceptionWorker.process`; the self-filter and obstacle map; eq. 2 (thresholds, scan, combine); static
scene, bodies and tracks; the distance estimate; the pose monitor; the rest (decode, admission, publishing)."""


class PerceptionWorker:
    def __init__(self, cfg: Config, *, session: Any = None, q_source: QSource | None = None,
                 index: ArmDepthIndex | None = None, clock: Callable[[], float] = time.monotonic,
                 publish_picture: bool = False, q_at: QAtSource | None = None, camera: CameraConfig | None = None,
                 on_snapshot: Callable[[PerceptionWorker, CObstacleSnapshot], None] | None = None) -> None:
        """``session``: an open Zenoh session to subscribe with (None: frames only via :meth:`submit`).
        ``camera``: which configured camera (default the first); ``on_snapshot``: called on this thread with
        each new snapshot (multi-camera fusion, controller/perception/fusion.py).

        ``q_source``: the configuration now (None: no self-filter, no distance estimate).
        ``q_at``: the configuration at a time on ``clock`` — preferred, because the arm keeps moving during the
        camera's latency and self-filtering at the processing-time q leaves its trailing pixels as a ghost
        C-obstacle right at q."""
        self.cfg = cfg
        self.session = session
        self.q_source = q_source
        self.q_at = q_at
        self.clock = clock
        self.camera = c = cfg.camera if camera is None else camera
        self.on_snapshot = on_snapshot
        geom, cam = geometry_from_config(cfg, c)
        self.mapper = CObstacleMapper(index if index is not None else load_or_build(cfg, camera=c), geom, cam,
                                      cfg.perception, c)
        self.decoder = FrameDecoder((c.width, c.height))
        # the self-filter's residual: a knocked camera makes the map untrustworthy (vision_stale)
        self.pose_monitor = PoseMonitor(cam, geom.arm, pad=cfg.perception.self_filter_pad_m, tol=self.mapper.self_tol)
        # identity / sequence / capture-time admission, refusals counted with the decoder's
        self.admission = FrameAdmission(c.name, c.depth_unit_m, c.max_frame_age_ms / 1e3, c.max_clock_skew_ms / 1e3,
                                        self.decoder.rejected)
        self.key = depth_key(cfg.zenoh.robot, c.name)
        self._snapshot: CObstacleSnapshot | None = None
        self._slot: bytes | DepthFrame | None = None
        self._event = threading.Event()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sub: Any = None
        self._pic_pub: Any = None
        self._bodies_pub: Any = None
        self._publish_picture = publish_picture
        self._last_picture = 0.0
        self.received = 0
        self.overwritten = 0
        self.processed = 0
        self.errors = 0
        self.no_arm_state = 0  # frames not mapped: the arm-state source had no state for them yet
        self._update_ms: deque[float] = deque(maxlen=256)
        self._cpu_ms: dict[str, deque[float]] = {k: deque(maxlen=256) for k in CPU_STAGES}
        self._e2e_ms: deque[float] = deque(maxlen=256)
        self._last_frame_clock: float | None = None

    # ------------------------------------------------------------------ lifecycle

    def warm_up(self) -> float:
        """Map one synthetic frame now (a plane at 1 m over the lower half, nothing above), so the per-frame
        kernels are compiled or loaded from numba's cache before the loop runs: on a fresh machine the first
        real frame would otherwise compile for seconds on the perception thread, holding the GIL the loop
        needs. Returns the seconds it took; the snapshot is thrown away (the mapper keeps no state). The
        C-Force's kernels are warmed by ``make_cforce``."""
        t0 = time.perf_counter()
        cam = self.camera
        depth = np.full((cam.height, cam.width), np.nan)
        depth[cam.height // 2:, :] = 1.0
        self.mapper.update(depth, np.zeros(self.mapper.geom.arm.n), stamp=self.clock())
        self.mapper.reset_tracks()
        return time.perf_counter() - t0

    def start(self) -> None:
        if self._thread is not None:
            return
        if self.session is not None:
            self._sub = self.session.declare_subscriber(self.key, self._on_sample)
            if self._publish_picture:
                import zenoh

                self._pic_pub = self.session.declare_publisher(
                    picture_key(self.cfg.zenoh.robot), congestion_control=zenoh.CongestionControl.DROP, express=True)
                self._bodies_pub = self.session.declare_publisher(
                    bodies_key(self.cfg.zenoh.robot), congestion_control=zenoh.CongestionControl.DROP, express=True)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"perception-{self.camera.name}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._event.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        for ent in (self._sub, self._pic_pub, self._bodies_pub):
            if ent is not None:
                with contextlib.suppress(Exception):  # session already closed: nothing left to undeclare
                    ent.undeclare()
        self._sub = self._pic_pub = self._bodies_pub = None

    # ------------------------------------------------------------------ input

    def _on_sample(self, sample: Any) -> None:
        payload = sample.payload
        if self.decoder.check_length(len(payload)):  # the wrong size is refused before it is copied
            self._put(payload.to_bytes())

    def submit(self, frame: bytes | DepthFrame) -> None:
        """Hand a frame in without Zenoh (lock-step simulation, tests); same one-slot semantics."""
        self._put(frame)

    def _put(self, item: bytes | DepthFrame) -> None:
        with self._lock:
            if self._slot is not None:
                self.overwritten += 1
            self._slot = item
            self.received += 1
        self._event.set()

    # ------------------------------------------------------------------ work

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self._event.wait(0.1):
                continue
            with self._lock:
                item, self._slot = self._slot, None
                self._event.clear()
            if item is None:
                continue
            try:
                self.process(item)
            except Exception:  # a bad frame or a bug must not kill perception; it shows in stats()
                self.errors += 1
                log.exception("perception update failed")

    def process(self, item: bytes | DepthFrame) -> CObstacleSnapshot | None:
        """Decode, map and publish one frame synchronously; returns the new snapshot (None if refused)."""
        c0 = time.thread_time()
        frame = self.decoder.decode(item) if isinstance(item, (bytes, bytearray, memoryview)) else item
        if frame is None or not self.admission.admit(frame, time.time()):
            return None
        now_clock, now_wall = self.clock(), time.time()
        stamp = now_clock - (now_wall - frame.stamp)  # capture time on our clock
        q: NDArray[np.float64] | None = None
        if self.q_at is not None:
            q = self.q_at(stamp)  # self-filter where the arm was when the frame was taken
        elif self.q_source is not None:
            q = self.q_source()
        if q is None and (self.q_at is not None or self.q_source is not None):
            # an arm-state source that has no state yet (before the first encoder sample): the self-filter
            # cannot remove the arm, whose own pixels would fill the C-space map (every cell occupied) and give
            # the C-Force a field from every side. Such a frame is not mapped; until one is, vision is not
            # established and the vision-lost fallback holds the arm (docs/perception.md)
            self.no_arm_state += 1
            return None
        depth = frame.metres()
        snap = self.mapper.update(depth, q, stamp=stamp, seq=frame.seq)
        c1 = time.thread_time()
        same_pad = self.mapper.self_pad == self.pose_monitor.pad
        self.pose_monitor.update(depth, q, self.mapper.renders_at(q) if same_pad else None)
        c2 = time.thread_time()
        e2e = (time.time() - frame.stamp) * 1e3
        snap = dataclasses.replace(snap, stats={**snap.stats, "e2e_ms": e2e,
                                                "pose_residual": self.pose_monitor.residual})
        self._snapshot = snap  # the swap the loop sees
        self._last_frame_clock = self.clock()
        self.processed += 1
        self._update_ms.append(snap.stats["update_ms"])
        self._e2e_ms.append(e2e)
        if self._pic_pub is not None and now_clock - self._last_picture >= 1.0 / self.cfg.perception.monitor_rate_hz:
            self._last_picture = now_clock
            self._pic_pub.put(encode_picture(snap, frame.stamp))
        if self._bodies_pub is not None and self.mapper.bodies is not None:  # every frame: small, for recorders
            self._bodies_pub.put(encode_bodies(snap, frame.stamp, self.camera.name))
        if self.on_snapshot is not None:
            self.on_snapshot(self, snap)
        c3 = time.thread_time()
        st = snap.stats
        cpu = self._cpu_ms
        cpu["frame"].append(1e3 * (c3 - c0))
        cpu["pose"].append(1e3 * (c2 - c1))
        cpu["other"].append(1e3 * ((c3 - c0) - (c2 - c1)) - st.get("cpu_ms", 0.0))
        for k in ("map", "eq2", "bodies", "distance"):
            cpu[k].append(st.get(f"cpu_{k}_ms", 0.0))
        return snap

    # ------------------------------------------------------------------ output

    def latest(self) -> CObstacleSnapshot | None:
        return self._snapshot

    def frame_age(self, now: float | None = None) -> float | None:
        """Seconds since the newest snapshot's frame was captured (on our clock)."""
        s = self._snapshot
        return None if s is None else (self.clock() if now is None else now) - s.stamp

    def vision_stale(self, now: float | None = None) -> bool:
        """True when no frame was processed within ``perception.stale_after_ms`` (or none yet), or when the
        self-filter's residual says the camera has moved (``pose_monitor``): the map cannot be trusted."""
        if self._last_frame_clock is None or self.pose_monitor.untrusted:
            return True
        t = self.clock() if now is None else now
        return (t - self._last_frame_clock) * 1e3 > self.cfg.perception.stale_after_ms

    def stats(self) -> dict[str, float]:
        s = self._snapshot
        out: dict[str, float] = {
            "frames_received": float(self.received), "frames_overwritten": float(self.overwritten),
            "frames_processed": float(self.processed), "errors": float(self.errors),
            "frames_rejected": float(sum(self.decoder.rejected.values())),
            "frames_no_arm_state": float(self.no_arm_state),
            "vision_stale": float(self.vision_stale()),
        }
        out.update({f"rejected_{k}": float(v) for k, v in self.decoder.rejected.items()})
        out.update(self.pose_monitor.stats())
        if self._update_ms:
            u = np.asarray(self._update_ms)
            out["update_ms_last"], out["update_ms_p50"], out["update_ms_p99"] = (
                float(u[-1]), float(np.percentile(u, 50)), float(np.percentile(u, 99)))
            out["e2e_ms_p50"] = float(np.percentile(np.asarray(self._e2e_ms), 50))
        for k, d in self._cpu_ms.items():  # thread CPU per frame and per stage (docs/perception.md "Cost")
            if d:
                out[f"cpu_{k}_ms_p50"] = float(np.percentile(np.asarray(d), 50))
        if s is not None:
            age = self.frame_age()
            out["frame_age_ms"] = 1e3 * age if age is not None else float("nan")
            out["occupied_cells"] = float(s.stats.get("occupied_cells", 0.0))
            out["occluded_cells"] = float(s.stats.get("occluded_cells", 0.0))
            out["min_distance_m"] = float("nan") if s.min_distance_m is None else float(s.min_distance_m)
            out.update(body_stats(s))
        return out

    def scene_status(self) -> dict[str, Any]:
        """The static scene's state for the service's status: reasons, and the background in use or why not."""
        b = self.mapper.bodies
        s = self._snapshot
        if b is None:
            return {"bodies": False}
        bg = b.background
        learned = None if bg is None else {"frames": bg.frames, "known_fraction": round(bg.known_fraction, 4),
                                           "created": bg.created}
        return {"bodies": True, "status": list(s.scene_status) if s is not None else [], "background": learned,
                "background_problem": b.background_problem, "static_boxes": len(self.cfg.perception.static_boxes)}

    def picture(self) -> bytes | None:
        """The newest snapshot as a compressed occupancy picture (controller.perception.picture)."""
        s = self._snapshot
        if s is None:
            return None
        return encode_picture(s, time.time() - (self.clock() - s.stamp))
