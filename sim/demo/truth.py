"""The simulated world's truth as a Zenoh side channel of the real-time plant process (the demo's hand).

The plant process owns the physics, so only it knows the arm's true q and where the hand/forearm are. A
``run_realtime(setup=...)`` hook (:func:`truth_setup`) adds the hand and forearm of a
:class:`~sim.experiments.hand_scenario.HandScenario` to the plant as compliant obstacles, moves their
kinematic mounts on the scenario clock, and publishes a truth document (true q, body poses, true clearance,
peak contact force per region since the last document) on ``softarm/<robot>/telemetry/sim_truth`` — under
``telemetry/*`` so ``softarm monitor --json`` records it beside the controller's telemetry. The scenario clock
starts when a ``get`` on ``softarm/<robot>/sim/demo`` arrives (the reply carries ``t0_mono``); before that
the hand waits at its start. The camera driver (``softarm camera --source sim --truth``) renders from the
latest truth document with :class:`TruthScene`, so it sees exactly what the plant simulates.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import can
import numpy as np

from sim.boards.board import SimBoards
from sim.plant.interface import PlantIO
from sim.scene.shapes import Capsule, Scene, Shape, Sphere, room

if TYPE_CHECKING:
    from sim.plant.arm import SoftArmPlant

log = logging.getLogger(__name__)

MOVE_RATE_HZ = 250.0  # hand mount updates (the mount carries a velocity, so the plant moves it in between)


def truth_key(robot: str) -> str:
    return f"softarm/{robot}/telemetry/sim_truth"


def start_key(robot: str) -> str:
    return f"softarm/{robot}/sim/demo"


def body_shapes(bodies: Sequence[dict[str, Any]]) -> list[Shape]:
    """Truth-document bodies as camera-scene shapes (centred in the arm plane, z = 0)."""
    out: list[Shape] = []
    for b in bodies:
        x, y = b["pos"]
        if b["kind"] == "circle":
            out.append(Sphere((x, y, 0.0), b["radius"]))
        else:
            dx, dy = b["half_length"] * math.cos(b["angle"]), b["half_length"] * math.sin(b["angle"])
            out.append(Capsule((x - dx, y - dy, 0.0), (x + dx, y + dy, 0.0), b["radius"]))
    return out


class TruthScene:
    """Camera side: the latest truth document from Zenoh; ``pose()`` (and ``scene()``) for the renderer."""

    def __init__(self, session: Any, robot: str, q_default: Sequence[float]) -> None:
        self._lock = threading.Lock()
        self._doc: dict[str, Any] | None = None
        self.received = 0
        self.q_default = np.asarray(q_default, dtype=float)
        self._sub = session.declare_subscriber(truth_key(robot), self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        try:
            doc = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with self._lock:
            self._doc = doc
            self.received += 1

    def latest(self) -> dict[str, Any] | None:
        with self._lock:
            return self._doc

    @staticmethod
    def _scene(doc: dict[str, Any] | None) -> Scene:
        return Scene([*room(), *body_shapes(doc["bodies"] if doc else [])])

    def scene(self) -> Scene:
        return self._scene(self.latest())

    def pose(self) -> tuple[np.ndarray, Scene, float]:
        """q, scene and the Unix time they were true, all from one document: a frame rendered from them is
        stamped with the time of the pose, not of the render (which can be a truth period or more later —
        at 2 rad/s that alone moves the arm's image by centimetres against the controller's q history)."""
        doc = self.latest()
        if doc is None:
            return self.q_default, self._scene(None), time.time()
        t_mono = float(doc.get("t_mono", time.monotonic()))
        stamp = time.time() - max(0.0, time.monotonic() - t_mono)
        return np.asarray(doc["q"], dtype=float), self._scene(doc), stamp

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._sub.undeclare()


class TruthChannel:
    """Plant side: hand bodies in the plant, their motion on the scenario clock, the truth publisher."""

    def __init__(self, plant: SoftArmPlant, lock: threading.Lock, robot: str, scenario: Any, session: Any,
                 publish_hz: float) -> None:
        from sim.experiments.hand_scenario import _bodies

        self.plant, self.lock, self.sc, self.session = plant, lock, scenario, session
        with lock:
            self.parts = _bodies(plant, scenario)
        self.t0: float | None = None
        self.published = 0
        self._seen = {p.region: 0 for p in self.parts}
        self._stop = threading.Event()
        self._pub = session.declare_publisher(truth_key(robot))
        self._q = session.declare_queryable(start_key(robot), self._on_start)
        self._period = 1.0 / publish_hz
        self._th = threading.Thread(target=self._run, name="softarm-sim-truth", daemon=True)
        self._th.start()

    def _on_start(self, query: Any) -> None:
        if self.t0 is None:
            self.t0 = time.monotonic()
        with contextlib.suppress(Exception):
            query.reply(query.key_expr, json.dumps({"ok": True, "t0_mono": self.t0}).encode())

    def scenario_t(self, now: float) -> float:
        return now - self.t0 if self.t0 is not None else -1.0

    def _run(self) -> None:
        from sim.experiments.hand_scenario import clearance

        nxt_pub = time.monotonic()
        while not self._stop.wait(1.0 / MOVE_RATE_HZ):
            now = time.monotonic()
            ts = self.scenario_t(now)
            p, v = self.sc.mount(max(ts, 0.0)) if ts >= 0 else self.sc.mount(-1.0)
            with self.lock:
                for part in self.parts:
                    c = p + part.offset
                    part.obstacle.move_to((float(c[0]), float(c[1])), (float(v[0]), float(v[1])), part.angle)
                if now < nxt_pub:
                    continue
                nxt_pub = max(nxt_pub + self._period, now)
                doc = self._document(ts, now, clearance(self.plant, self.parts))
            with contextlib.suppress(Exception):
                self._pub.put(json.dumps(doc).encode())
                self.published += 1

    def _document(self, ts: float, now: float, clear_m: float) -> dict[str, Any]:
        bodies, peak = [], {}
        for part in self.parts:
            ob = part.obstacle
            _t, f = ob.history.arrays()
            seen = self._seen[part.region]
            peak[part.region] = round(float(f[seen:].max()) if f.size > seen else float(ob.force_n), 3)
            self._seen[part.region] = int(f.size)
            if f.size > 200_000:  # keep memory bounded on long runs (the peak since last is all we publish)
                ob.history.clear()
                self._seen[part.region] = 0
            bodies.append({"region": part.region, "kind": ob.spec.kind, "pos": [round(float(x), 5) for x in
                                                                               ob.position_m],
                           "angle": round(float(ob.body.angle), 5), "radius": ob.spec.radius_m,
                           "half_length": ob.spec.half_length_m})
        return {"t": round(ts, 4), "t_mono": now, "plant_t": round(self.plant.time, 4),
                "q": [round(float(x), 5) for x in self.plant.q], "bodies": bodies,
                "clearance_m": round(clear_m, 5), "force_peak_n": peak}

    def close(self) -> None:
        self._stop.set()
        self._th.join(timeout=2.0)
        for ent in (self._q, self._pub):
            with contextlib.suppress(Exception):
                ent.undeclare()
        self.session.close()


def truth_setup(robot: str, scenario: Any, listen: Sequence[str], publish_hz: float, config_file: str = ""
                ) -> Callable[[SimBoards, PlantIO, threading.Lock, can.BusABC], Callable[[], None]]:
    """A ``run_realtime(setup=...)`` hook opening the truth channel (closed at shutdown).

    The channel *listens* on its own endpoint and its readers connect to it: Zenoh peers do not route for
    one another, so two peers that both only connect to the controller would never hear each other.
    ``config_file``: the listener's Zenoh config (the demo's: user/password identities, as the controller's)."""

    def setup(boards: SimBoards, plant: PlantIO, lock: threading.Lock, bus: can.BusABC) -> Callable[[], None]:
        from drivers.zenoh_session import open_session
        from sim.faults.control import _ordinary_scheduling

        with _ordinary_scheduling():
            session = open_session(listen=list(listen), connect=[], config_file=config_file or None)
        from sim.plant.arm import SoftArmPlant

        if not isinstance(plant, SoftArmPlant):
            raise TypeError("the truth channel needs the pymunk SoftArmPlant (it adds the hand to it)")
        ch = TruthChannel(plant, lock, robot, scenario, session, publish_hz)
        print(f"sim plant: truth channel on {truth_key(robot)} at {publish_hz:g} Hz, scenario start on "
              f"{start_key(robot)} (listening on {list(listen)})", flush=True)
        return ch.close

    return setup
