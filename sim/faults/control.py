"""Fault injection into a running ``softarm sim plant`` over Zenoh (``softarm/<robot>/sim/fault``).

Real-time fault tests drive the plant process from outside: a ``get`` (or ``put``) on the fault key with a
JSON command flips a board's fault switch, a plant sensor fault, stalls the boards, or puts raw frames
(including error frames) on the bus. The reply carries ``t_mono`` — ``time.monotonic()`` when the fault
took effect — which is the controller's clock too (both CLOCK_MONOTONIC on one host), so a test measures
detection latency against the controller's supervisor transitions without guessing. docs/faults.md lists
the commands.

Commands (one JSON object):

- ``{"board": "encoder" | "valve_j1".. | NODE_ID, "fault": "silent" | "bad_crc" | "frozen_counter" | "clear"}``
- ``{"sensor": "encoder" | "pressure", "joint": J, "muscle": 0|1, "fault": "stuck" | "noisy" | "clear",
  "std": S}`` (joint from 0; ``std`` in rad or bar for ``noisy``)
- ``{"stall_ms": MS}``: boards and plant freeze for MS (≤ 2000) — nothing is answered or sent
- ``{"frames": [{"id": ID, "data": HEX, "error_frame": bool, "extended": bool}, ...]}``: raw frames on the bus
- ``{"clear": "all"}``: every board and sensor fault off
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import can

from drivers.can.layout import BoardLayout
from sim.boards.board import SimBoards
from sim.plant.interface import PlantIO

log = logging.getLogger(__name__)

BOARD_FAULTS = ("silent", "bad_crc", "frozen_counter")
MAX_STALL_MS = 2000.0
MAX_FRAMES = 1000


def fault_key(robot: str) -> str:
    return f"softarm/{robot}/sim/fault"


class FaultError(ValueError):
    """A fault command that cannot be applied (the reason goes back in the reply)."""


class FaultControl:
    """Applies fault commands to the boards and plant of one plant process (any thread; takes ``lock``)."""

    def __init__(self, boards: SimBoards, plant: PlantIO, layout: BoardLayout, bus: can.BusABC,
                 lock: threading.Lock) -> None:
        self.boards, self.plant, self.layout, self.bus, self.lock = boards, plant, layout, bus, lock
        self.names: dict[str, int] = {f"valve_j{v.joint + 1}": v.node_id for v in layout.valve}
        self.names["encoder"] = layout.encoder_node_id
        self.applied = 0
        self.stalls = 0

    def _node(self, name: Any) -> int:
        if isinstance(name, int) and not isinstance(name, bool) and name in self.names.values():
            return name
        if isinstance(name, str) and name in self.names:
            return self.names[name]
        raise FaultError(f"board {name!r}: one of {', '.join(self.names)} or their node ids")

    def apply(self, doc: Any) -> dict[str, Any]:
        """Apply one command; returns the reply (``ok``, ``reason``, ``t_mono``)."""
        try:
            if not isinstance(doc, dict):
                raise FaultError("command must be a JSON object")
            detail = self._apply(doc)
        except FaultError as exc:
            return {"ok": False, "reason": str(exc), "t_mono": time.monotonic()}
        self.applied += 1
        return {"ok": True, "reason": "", **detail}

    def apply_bytes(self, payload: bytes) -> dict[str, Any]:
        try:
            doc = json.loads(payload.decode("utf-8", "replace") or "{}")
        except json.JSONDecodeError as exc:
            return {"ok": False, "reason": f"not JSON: {exc.msg}", "t_mono": time.monotonic()}
        return self.apply(doc)

    def _apply(self, doc: dict[str, Any]) -> dict[str, Any]:
        if "board" in doc:
            node, fault = self._node(doc["board"]), doc.get("fault")
            if fault not in (*BOARD_FAULTS, "clear"):
                raise FaultError(f"board fault {fault!r}: one of {', '.join(BOARD_FAULTS)}, clear")
            with self.lock:
                f = self.boards.faults(node)
                for name in BOARD_FAULTS:
                    setattr(f, name, name == fault)
                t = time.monotonic()
            return {"t_mono": t, "node": node}
        if "sensor" in doc:
            return self._sensor(doc)
        if "stall_ms" in doc:
            ms = doc["stall_ms"]
            if not isinstance(ms, (int, float)) or not 0 < ms <= MAX_STALL_MS:
                raise FaultError(f"stall_ms must be in (0, {MAX_STALL_MS:g}]")
            started = threading.Event()
            box: dict[str, float] = {}

            def hold() -> None:  # on its own thread, so the reply goes out while the boards are frozen
                with self.lock:
                    box["t"] = time.monotonic()
                    started.set()
                    time.sleep(float(ms) / 1000.0)
                self.stalls += 1

            threading.Thread(target=hold, name="softarm-sim-stall", daemon=True).start()
            started.wait(1.0)
            return {"t_mono": box.get("t", time.monotonic()), "stall_ms": ms}
        if "frames" in doc:
            return {"t_mono": time.monotonic(), "sent": self.send_frames(doc["frames"])}
        if doc.get("clear") == "all":
            with self.lock:
                for node in self.names.values():
                    f = self.boards.faults(node)
                    for name in BOARD_FAULTS:
                        setattr(f, name, False)
                clear = getattr(self.plant, "clear_faults", None)
                if clear is not None:
                    clear()
                t = time.monotonic()
            return {"t_mono": t}
        raise FaultError("unknown fault command; keys: board, sensor, stall_ms, frames, clear")

    def _sensor(self, doc: dict[str, Any]) -> dict[str, Any]:
        from sim.plant.sensors import SensorFault

        kind, joint, fault = doc["sensor"], doc.get("joint", 0), doc.get("fault")
        if kind not in ("encoder", "pressure"):
            raise FaultError("sensor must be encoder or pressure")
        if not isinstance(joint, int) or not 0 <= joint < self.layout.n_joints:
            raise FaultError(f"joint must be 0..{self.layout.n_joints - 1}")
        if fault == "stuck":
            sf: SensorFault | None = SensorFault.stuck_at_last()
        elif fault == "noisy":
            std = doc.get("std", 0.01)
            if not isinstance(std, (int, float)) or not 0.0 <= std <= 10.0:
                raise FaultError("std must be in [0, 10]")
            sf = SensorFault.noisy(float(std))
        elif fault == "clear":
            sf = None
        else:
            raise FaultError("sensor fault must be stuck, noisy or clear")
        with self.lock:
            if kind == "encoder":
                fn = getattr(self.plant, "set_encoder_fault", None)
                if fn is None:
                    raise FaultError("this plant has no sensor faults")
                fn(joint, sf)
            else:
                fn = getattr(self.plant, "set_pressure_fault", None)
                muscle = doc.get("muscle", 0)
                if fn is None or muscle not in (0, 1):
                    raise FaultError("muscle must be 0 or 1 (and the plant must have sensor faults)")
                fn(joint, muscle, sf)
            t = time.monotonic()
        return {"t_mono": t}

    def send_frames(self, frames: Any) -> int:
        if not isinstance(frames, list) or len(frames) > MAX_FRAMES:
            raise FaultError(f"frames must be a list of at most {MAX_FRAMES}")
        msgs = [frame_from_doc(f) for f in frames]
        n = 0
        for m in msgs:
            try:
                self.bus.send(m)
                n += 1
            except (can.CanError, OSError):
                pass
        return n


@contextlib.contextmanager
def _ordinary_scheduling() -> Iterator[None]:
    """SCHED_OTHER for the calling thread while the block runs (threads created inside inherit it).

    ``softarm sim plant`` may run under ``chrt -f`` so the simulated boards keep their deadlines; a Zenoh
    runtime started from such a thread would run its I/O threads at the boards' priority, and a busy one
    (a peer joining, a congested link) then delays the board loop on its core."""
    try:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    except (AttributeError, OSError):
        yield
        return
    changed = policy != os.SCHED_OTHER
    if changed:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    try:
        yield
    finally:
        if changed:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, policy, param)


def frame_from_doc(f: Any) -> can.Message:
    """``{"id": int, "data": hex, "error_frame": bool, "extended": bool}`` → a python-can Message."""
    if not isinstance(f, dict) or not isinstance(f.get("id"), int):
        raise FaultError("each frame needs an integer id")
    try:
        data = bytes.fromhex(str(f.get("data", "")))
    except ValueError as exc:
        raise FaultError(f"frame data is not hex: {exc}") from exc
    ext = bool(f.get("extended", False))
    if not 0 <= f["id"] < (1 << 29 if ext else 1 << 11) or len(data) > 8:
        raise FaultError("frame id out of range or more than 8 data bytes")
    return can.Message(arbitration_id=f["id"], data=data, is_extended_id=ext,
                       is_error_frame=bool(f.get("error_frame", False)))


class ZenohFaultChannel:
    """The fault key on a Zenoh session: a queryable (reply = the result) and a subscriber (fire and forget)."""

    def __init__(self, control: FaultControl, robot: str, listen: Sequence[str], connect: Sequence[str]) -> None:
        from drivers.zenoh_session import open_session

        self.control = control
        self.key = fault_key(robot)
        with _ordinary_scheduling():  # Zenoh's threads inherit it: never compete with the FIFO board loop
            self.session = open_session(listen=list(listen), connect=list(connect))
        self._q = self.session.declare_queryable(self.key, self._on_query)
        self._sub = self.session.declare_subscriber(self.key, self._on_put)

    def _on_query(self, query: Any) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            out = self.control.apply_bytes(payload)
            query.reply(self.key, json.dumps(out).encode())
        except Exception:  # noqa: BLE001 - a broken command must not kill the Zenoh thread
            log.exception("fault query failed")

    def _on_put(self, sample: Any) -> None:
        try:
            out = self.control.apply_bytes(sample.payload.to_bytes())
            if not out["ok"]:
                log.warning("fault command refused: %s", out["reason"])
        except Exception:  # noqa: BLE001
            log.exception("fault put failed")

    def close(self) -> None:
        for ent in (self._q, self._sub):
            with contextlib.suppress(Exception):  # closing twice is fine
                ent.undeclare()
        self.session.close()


def fault_setup(robot: str, listen: Sequence[str], connect: Sequence[str]
                ) -> Callable[[SimBoards, PlantIO, threading.Lock, can.BusABC], Callable[[], None]]:
    """A ``run_realtime(setup=...)`` hook that opens the fault channel (and closes it at shutdown)."""

    def setup(boards: SimBoards, plant: PlantIO, lock: threading.Lock, bus: can.BusABC) -> Callable[[], None]:
        ch = ZenohFaultChannel(FaultControl(boards, plant, boards.layout, bus, lock), robot, listen, connect)
        print(f"sim plant: fault channel on {ch.key} (listen {list(listen)} connect {list(connect)})", flush=True)
        return ch.close

    return setup
