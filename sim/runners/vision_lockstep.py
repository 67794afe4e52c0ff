"""The simulated depth camera and perception on the lock-step runner's simulated time.

Every camera period the scene (static shapes + the plant's force plate and obstacles where the physics has
them now) is rendered with the arm at its *true* q (``sim.scene.camera``: noise, invalid pixels, range); the frame
is delivered ``latency_ms`` later and mapped (paper eq. 2, ``CObstacleMapper``) with the self-filter at the
configuration the controller estimated at capture time (or, optionally, at processing time as the real
worker's ``q_source`` does; see ``SimVision``). The snapshot (stamped
with the capture time) is what the service's ``perception.latest()`` returns until the next one. Processing
is instantaneous in simulated time unless ``processing_s`` is given. Deterministic for a seed: the only
randomness is the camera's noise stream.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.config import Config
from controller.control.arm_model import ArmModel
from controller.perception.cobstacle import CObstacleSnapshot
from controller.perception.fusion import CameraMemory, fuse
from controller.perception.mapper import CObstacleMapper
from controller.perception.precompute import ArmDepthIndex, geometry_from_config, load_or_build
from sim.plant.arm import SoftArmPlant
from sim.plant.contact import ForcePlate, Obstacle
from sim.scene.camera import SimDepthCamera
from sim.scene.shapes import Capsule, Scene, Shape, Sphere

FloatArray = NDArray[np.float64]
QSource = Callable[[], FloatArray]

def plate_shape(plate: ForcePlate) -> Shape:
    """The force plate where the physics has it now: a capsule along its face, as thick as the plate."""
    half_w, r = 0.5 * plate.spec.width_m, 0.5 * plate.spec.thickness_m
    a = plate.body.local_to_world((0.0, -half_w + r))
    b = plate.body.local_to_world((0.0, half_w - r))
    return Capsule((a.x, a.y, 0.0), (b.x, b.y, 0.0), r)


def obstacle_shape(ob: Obstacle) -> Shape:
    """A plant circle as a sphere, a capsule as a capsule, centred in the arm plane (z = 0)."""
    x, y = ob.position_m
    s = ob.spec
    if s.kind == "circle":
        return Sphere((x, y, 0.0), s.radius_m)
    ang = ob.body.angle
    dx, dy = s.half_length_m * math.cos(ang), s.half_length_m * math.sin(ang)
    return Capsule((x - dx, y - dy, 0.0), (x + dx, y + dy, 0.0), s.radius_m)


def plant_scene(plant: SoftArmPlant, static: list[Shape] | None = None) -> Scene:
    """A scene whose moving part reads the plant: the camera sees the plate and obstacles the arm can hit."""
    moving: list[Callable[[float], Shape]] = []
    if plant.plate is not None:
        plate = plant.plate
        moving.append(lambda _t: plate_shape(plate))
    for ob in plant.obstacles:
        moving.append(lambda _t, o=ob: obstacle_shape(o))  # type: ignore[misc]
    return Scene(list(static or []), moving)


def experiment_config(cfg: Config, grid: int | None = None, cache_dir: str | None = None) -> Config:
    """``cfg`` with the perception grid / cache directory overridden (None: keep)."""
    per = cfg.perception
    per = replace(per, grid=per.grid if grid is None else grid, cache_dir=per.cache_dir if cache_dir is None
                  else cache_dir)
    return replace(cfg, perception=per)


@dataclass
class _Pending:
    deliver_t: float
    capture_t: float
    seq: int
    depth_m: FloatArray
    q_capture: FloatArray


@dataclass
class _SimCam:
    """One simulated camera: its sensor, its own index and mapper, frames in flight, its newest snapshot."""

    name: str
    camera: SimDepthCamera
    mapper: CObstacleMapper
    period: float
    latency: float
    next_capture: float
    pending: deque[_Pending]
    snapshot: CObstacleSnapshot | None = None
    last_processed: float = -math.inf
    seq: int = 0


class SimVision:
    """Camera(s) + perception as a runner hook (``runner.hooks.append(vision.hook)``) and perception source.

    Every configured camera (``camera:`` may be a list) renders the same scene from its own pose, with its
    own rate, latency, noise stream and precomputed index; with more than one, the snapshot is their per-cell
    fusion (controller/perception/fusion.py) over the cameras that delivered within
    ``perception.stale_after_ms`` — :meth:`drop_camera` takes one away to show the map degrading to the
    others, with what the dropped one last saw occupied kept and grown (``CameraMemory``, as the service's
    ``FusedWorker`` does)."""

    def __init__(self, cfg: Config, scene: Scene, q_true: QSource, q_estimate: QSource | None = None, *,
                 seed: int = 0, index: ArmDepthIndex | None = None, processing_s: float = 0.0,
                 start_s: float = 0.0, self_filter_at: str = "capture",
                 indexes: dict[str, ArmDepthIndex] | None = None) -> None:
        """``self_filter_at``: "capture" removes the arm's own pixels at the estimate of q when the frame was
        taken (the loop keeps it; matches the frame's stamp), "processing" at the estimate when it is mapped
        (what ``PerceptionWorker`` does with its ``q_source``): with 60 ms latency and a fast arm the latter
        leaves the arm's own trailing pixels in the frame, which map as a ghost C-obstacle right at q.
        ``index``: the first camera's index; ``indexes``: by camera name (missing ones are loaded/built)."""
        if self_filter_at not in ("capture", "processing"):
            raise ValueError(f"self_filter_at must be 'capture' or 'processing', got {self_filter_at!r}")
        self.self_filter_at = self_filter_at
        self.cfg = cfg
        self.arm = ArmModel.from_config(cfg.robot)
        given = dict(indexes or {})
        if index is not None:
            given.setdefault(cfg.camera.name, index)
        self.cams: list[_SimCam] = []
        for k, c in enumerate(cfg.cameras):
            geom, cam = geometry_from_config(cfg, c)
            ix = given.get(c.name) or load_or_build(cfg, camera=c, say=lambda _m: None)
            self.cams.append(_SimCam(c.name, SimDepthCamera(c, self.arm, scene, seed + 7919 * k),
                                     CObstacleMapper(ix, geom, cam, cfg.perception, c), 1.0 / c.rate_hz,
                                     c.latency_ms * 1e-3, start_s, deque()))
        self.camera = self.cams[0].camera
        self.mapper = self.cams[0].mapper
        self.q_true = q_true
        self.q_estimate = q_estimate if q_estimate is not None else q_true
        self.frame_period = self.cams[0].period
        self.latency = self.cams[0].latency
        self.processing_s = processing_s
        self.stop_at = math.inf  # every camera dies: no frame is captured at or after this time
        self.stale_s = cfg.perception.stale_after_ms * 1e-3
        self._snapshot: CObstacleSnapshot | None = None
        self.dead: dict[str, float] = {}
        # several cameras: a dead one's last occupancy stays in the fused map, grown (the service's FusedWorker code)
        self.memory = CameraMemory(cfg, self.q_estimate)
        self.processed = 0
        self.update_ms: list[float] = []
        self.log: list[dict[str, Any]] = []  # per processed frame: times, cells, distance estimate

    @property
    def seq(self) -> int:
        return sum(c.seq for c in self.cams)

    def drop_camera(self, name: str, at_s: float = 0.0) -> None:
        """Camera ``name`` delivers nothing from ``at_s`` on (unplugged, covered, its driver died)."""
        if name not in {c.name for c in self.cams}:
            raise ValueError(f"no camera {name!r}")
        self.dead[name] = at_s

    def hook(self, now: float) -> None:
        """Capture the frames due by ``now``, then map the ones whose latency has passed."""
        changed = False
        for c in self.cams:
            while c.next_capture <= now + 1e-12:
                t = c.next_capture
                c.next_capture = t + c.period
                if t >= min(self.dead.get(c.name, math.inf), self.stop_at):
                    continue
                c.seq += 1
                depth = c.camera.render_metres(self.q_true(), t)
                c.pending.append(_Pending(t + c.latency + self.processing_s, t, c.seq, depth,
                                          np.array(self.q_estimate(), dtype=float)))
            while c.pending and c.pending[0].deliver_t <= now + 1e-12:
                p = c.pending.popleft()
                q = p.q_capture if self.self_filter_at == "capture" else np.array(self.q_estimate(), dtype=float)
                c.snapshot = c.mapper.update(p.depth_m, q, stamp=p.capture_t, seq=p.seq)
                c.last_processed = now
                changed = True
        if not changed:
            return
        if len(self.cams) == 1:
            snap = self.cams[0].snapshot
        else:
            fresh = [c for c in self.cams if c.snapshot is not None and now - c.last_processed <= self.stale_s]
            snap = fuse([c.snapshot for c in fresh], [c.name for c in fresh],  # type: ignore[misc]
                        grey_counts=self.cfg.perception.grey_policy == "occupied")
            snap = self.memory.apply(snap, [(c.name, c.snapshot, c in fresh) for c in self.cams], now,
                                     live={c.name: c.snapshot for c in fresh})  # type: ignore[misc]
        assert snap is not None
        self._snapshot = snap
        self.processed += 1
        self.update_ms.append(float(snap.stats["update_ms"]))
        self.log.append({"t": now, "capture_t": snap.stamp, "occupied": int(snap.stats["occupied_cells"]),
                         "occluded": int(snap.stats["occluded_cells"]), "min_distance_m": snap.min_distance_m,
                         "cameras": int(snap.stats.get("cameras_fused", 1))})

    def latest(self) -> CObstacleSnapshot | None:
        return self._snapshot


class CamerasStale:
    """A :class:`SimVision` as the service sees its ``FusedWorker``: vision is stale when nothing was mapped
    yet, or when *every* camera's newest frame is older than ``seconds``. (A fused snapshot carries its oldest
    camera's stamp, so its own age would call vision lost for a frame period each time one camera of several
    stops; with one camera the two rules are the same.)"""

    def __init__(self, vision: SimVision, seconds: float) -> None:
        self.vision = vision
        self.seconds = seconds

    def latest(self) -> CObstacleSnapshot | None:
        return self.vision.latest()

    def vision_stale(self, now: float | None = None) -> bool:
        if now is None or self.vision.latest() is None:
            return True
        return all(c.snapshot is None or now - c.snapshot.stamp > self.seconds for c in self.vision.cams)


def build_index(cfg: Config) -> ArmDepthIndex:
    """The cached arm depth index for ``cfg`` (built once, minutes at most at 32^3 / 160x120)."""
    return load_or_build(cfg, say=lambda _m: None)
