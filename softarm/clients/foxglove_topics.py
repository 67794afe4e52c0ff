"""Telemetry as Foxglove topics: one converter for the live view (``softarm foxglove``) and the recording
(``softarm record``), so a recording opens with the same layout (config/foxglove/softarm.layout.json).

Every message is JSON with a JSON Schema whose title is the Foxglove well-known type (``foxglove.SceneUpdate``,
``foxglove.PointCloud``, ``foxglove.RawImage``, ``foxglove.Log``, ``foxglove.FrameTransform``), which Foxglove
renders natively; bytes are base64, as Foxglove's JSON encoding wants. Topics (docs/foxglove.md):

- ``/softarm/scene``: the arm as capsules at the measured q, the reference q_ref as a translucent ghost, and
  the simulated bodies of a demo (its truth channel), in frame ``softarm`` (the arm's x-y plane, y up);
- ``/softarm/tf``: ``world`` (z up, Foxglove's default) → ``softarm``;
- ``/softarm/obstacle_points``: the depth frame's valid points near the arm, decimated (needs depth frames);
- ``/softarm/cobstacle_slice``: the C-obstacle picture's q1-q2 slice at the current q3 cell, as an image
  (red: occupied, light grey: hidden/invalid, dark: free; cyan: q, green: q_ref);
- ``/softarm/safety``: F_R and its norm, stiffness, distance, and every field about separation, approach,
  contact or fallback the controller sends (names it does not know pass through unchanged);
- ``/softarm/supervisor``: a ``foxglove.Log`` line for every change of supervisor state, vision, stall,
  fallback or contact fields, every command reply and the liveliness token.

The converter is tolerant: a payload missing a field yields the messages that do not need it; a field it
does not know is passed through (``/softarm/safety``) or ignored; a payload that does not decode is skipped.
"""

from __future__ import annotations

import base64
import json
import math
import struct
import time
import zlib
from collections.abc import Iterable
from typing import Any

import numpy as np

from softarm.clients.mcap_schemas import schema_for

SCENE, TF, POINTS, SLICE, SAFETY, SUPERVISOR = ("/softarm/scene", "/softarm/tf", "/softarm/obstacle_points",
                                                "/softarm/cobstacle_slice", "/softarm/safety",
                                                "/softarm/supervisor")
FRAME = "softarm"
MAX_POINTS = 6000
SCENE_HZ = 30.0  # scene updates at most this often (telemetry comes at 50 Hz or more; the eye needs less)
POINTS_HZ = 5.0  # depth frames turned into points at most this often (30-90 Hz frames; each is ~20k pixels)
SLICE_PX = 8  # pixels per C-space cell in the slice image
#: /softarm/safety passes through every field whose name contains one of these (other engineers' additions)
SAFETY_WORDS = ("separation", "approach", "contact", "fallback", "distance", "clearance", "ssm", "speed_limit",
                "bodies", "nearest_link")
#: a change of any of these state fields is a supervisor log line
WATCHED = ("state", "reason", "vision_stale", "stall", "policy")

Message = tuple[str, dict[str, Any], dict[str, Any]]  # (topic, JSON schema, message)


def _schema(title: str, props: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props or {}}


_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
_PRIM = {"type": "array", "items": {"type": "object", "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR}}}

SCHEMAS: dict[str, dict[str, Any]] = {
    SCENE: _schema("foxglove.SceneUpdate", {
        "deletions": {"type": "array"},
        "entities": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
            "lifetime": _TIME, "frame_locked": {"type": "boolean"}, "metadata": {"type": "array"},
            "spheres": _PRIM, "cylinders": _PRIM, "cubes": _PRIM, "arrows": {"type": "array"},
            "lines": {"type": "array"}, "texts": {"type": "array"}, "triangles": {"type": "array"},
            "models": {"type": "array"}}}}}),
    TF: _schema("foxglove.FrameTransform", {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                                            "child_frame_id": {"type": "string"}, "translation": _VEC3,
                                            "rotation": _QUAT}),
    POINTS: _schema("foxglove.PointCloud", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE, "point_stride": {"type": "integer"},
        "fields": {"type": "array", "items": {"type": "object", "properties": {
            "name": {"type": "string"}, "offset": {"type": "integer"}, "type": {"type": "integer"}}}},
        "data": {"type": "string", "contentEncoding": "base64"}}),
    SLICE: _schema("foxglove.RawImage", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "width": {"type": "integer"},
        "height": {"type": "integer"}, "encoding": {"type": "string"}, "step": {"type": "integer"},
        "data": {"type": "string", "contentEncoding": "base64"}}),
    SAFETY: _schema("softarm.Safety", {
        "t": {"type": "number"}, "state": {"type": "string"}, "f_r": {"type": "array", "items": {"type": "number"}},
        "f_r_norm_nm": {"type": "number"}, "stiffness_pct": {"type": "array", "items": {"type": "number"}},
        "stiffness_min_pct": {"type": "number"}, "min_distance_m": {"type": ["number", "null"]},
        "vision_stale": {"type": "boolean"}}),
    SUPERVISOR: _schema("foxglove.Log", {
        "timestamp": _TIME, "level": {"type": "integer"}, "message": {"type": "string"}, "name": {"type": "string"},
        "file": {"type": "string"}, "line": {"type": "integer"}}),
}

INFO, WARNING, ERROR = 2, 3, 4
_Q_ROT = {"x": math.sqrt(0.5), "y": 0.0, "z": 0.0, "w": math.sqrt(0.5)}  # +90° about x: the arm's y up is z up


def _stamp(ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def _pose(x: float, y: float, z: float = 0.0, q: dict[str, float] | None = None) -> dict[str, Any]:
    return {"position": {"x": x, "y": y, "z": z}, "orientation": q or {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _z_to(dx: float, dy: float) -> dict[str, float]:
    """The quaternion turning +z (a Foxglove cylinder's axis) onto the in-plane direction (dx, dy, 0)."""
    n = math.hypot(dx, dy)
    if n < 1e-12:
        return {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    ax, ay = -dy / n, dx / n  # z × d, normalised; the angle is 90°
    s = math.sqrt(0.5)
    return {"x": ax * s, "y": ay * s, "z": 0.0, "w": s}


def capsule(p0: Iterable[float], p1: Iterable[float], radius: float,
            color: dict[str, float]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(cylinders, spheres) drawing a capsule between two points of the arm plane."""
    (x0, y0), (x1, y1) = list(p0)[:2], list(p1)[:2]
    d = 2.0 * radius
    length = math.hypot(x1 - x0, y1 - y0)
    cyl = [{"pose": _pose(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0, _z_to(x1 - x0, y1 - y0)),
            "size": {"x": d, "y": d, "z": length}, "color": color, "bottom_scale": 1.0, "top_scale": 1.0}]
    sph = [{"pose": _pose(x, y), "size": {"x": d, "y": d, "z": d}, "color": color} for x, y in ((x0, y0), (x1, y1))]
    return cyl, sph


def _vec(doc: dict[str, Any], key: str, n: int | None = None) -> np.ndarray | None:
    v = doc.get(key)
    if not isinstance(v, list) or not v or (n is not None and len(v) != n):
        return None
    try:
        a = np.array([np.nan if x is None else float(x) for x in v])
    except (TypeError, ValueError):
        return None
    return a if np.all(np.isfinite(a)) else None


class FoxgloveTopics:
    """Stateful converter: ``feed(key, payload, t_ns)`` → the Foxglove messages that sample produces."""

    def __init__(self, cfg: Any, robot: str | None = None, *, max_points: int = MAX_POINTS,
                 scene_hz: float = SCENE_HZ, points_hz: float = POINTS_HZ) -> None:
        from controller.control.arm_model import ArmModel

        self.cfg = cfg
        self.robot = robot or cfg.zenoh.robot
        self.root = f"softarm/{self.robot}"
        self.arm = ArmModel.from_config(cfg.robot)
        self.max_points = max_points
        self._camera: Any = None
        self._camera_shape: tuple[int, int] | None = None
        self._camera_problem: str | None = None
        self.state: dict[str, Any] | None = None
        self.truth: dict[str, Any] | None = None
        self.picture: Any = None
        self._watched: dict[str, Any] = {}
        self._tf_sent_ns: int | None = None
        self._scene_period_ns = int(1e9 / scene_hz) if scene_hz > 0 else 0
        self._scene_next_ns: int | None = None
        self._points_period_ns = int(1e9 / points_hz) if points_hz > 0 else 0
        self._points_next_ns: int | None = None
        self._rays: np.ndarray | None = None
        self.skipped = 0

    # ------------------------------------------------------------------ entry point
    def feed(self, key: str, payload: bytes, t_ns: int | None = None) -> list[Message]:
        """Messages for one received sample; a sample that does not decode gives none (and is counted)."""
        t_ns = time.time_ns() if t_ns is None else t_ns
        tail = key[len(self.root) + 1:] if key.startswith(self.root + "/") else ""
        try:
            if tail == "telemetry/state":
                return self._on_state(json.loads(payload), t_ns)
            if tail == "telemetry/sim_truth":
                doc = json.loads(payload)
                self.truth = doc if isinstance(doc, dict) else None
                return []
            if tail == "perception/occupancy":
                from controller.perception.picture import decode_picture

                self.picture = decode_picture(payload)
                return self._slice(t_ns)
            if tail == "cmd/reply":
                return self._on_reply(json.loads(payload), t_ns)
            if tail == "alive":
                doc = json.loads(payload)
                alive = bool(doc.get("alive")) if isinstance(doc, dict) else False
                return [self._log(t_ns, INFO if alive else WARNING,
                                  "controller alive" if alive else "controller gone (liveliness token withdrawn)")]
            if tail.startswith("camera/") and tail.endswith("/depth"):
                return self._points(payload, t_ns)
        except (ValueError, TypeError, KeyError, AttributeError, IndexError, struct.error, zlib.error):
            self.skipped += 1
        return []

    # ------------------------------------------------------------------ state → scene, safety, log
    def _on_state(self, doc: Any, t_ns: int) -> list[Message]:
        if not isinstance(doc, dict):
            self.skipped += 1
            return []
        self.state = doc
        out: list[Message] = []
        if self._tf_sent_ns is None or t_ns - self._tf_sent_ns > 1_000_000_000:  # static; again for late joiners
            self._tf_sent_ns = t_ns
            out.append((TF, SCHEMAS[TF], {"timestamp": _stamp(t_ns), "parent_frame_id": "world",
                                          "child_frame_id": FRAME, "translation": {"x": 0.0, "y": 0.0, "z": 0.0},
                                          "rotation": _Q_ROT}))
        if self._scene_next_ns is None or t_ns >= self._scene_next_ns or doc.get("state") != self._watched.get("state"):
            scene = self._scene(doc, t_ns)
            if scene is not None:
                self._scene_next_ns = t_ns + self._scene_period_ns
                out.append((SCENE, SCHEMAS[SCENE], scene))
        out.append((SAFETY, SCHEMAS[SAFETY], self._safety(doc)))
        out += self._changes(doc, t_ns)
        if self.picture is not None and self._q_cell_changed(doc):
            out += self._slice(t_ns)
        return out

    def _arm_entity(self, ident: str, q: np.ndarray, color: dict[str, float], t_ns: int) -> dict[str, Any]:
        p = self.arm.joint_positions(q)
        cyls: list[dict[str, Any]] = []
        sphs: list[dict[str, Any]] = []
        for i in range(self.arm.n):
            c, s = capsule(p[i], p[i + 1], 0.5 * float(self.arm.widths[i]), color)
            cyls += c
            sphs += s
        bx, by = float(self.arm.base[0]), float(self.arm.base[1])
        cubes = [{"pose": _pose(bx, by - 0.03), "size": {"x": 0.12, "y": 0.06, "z": 0.12},
                  "color": _color(0.35, 0.35, 0.4, color["a"])}] if ident == "arm" else []
        return {"timestamp": _stamp(t_ns), "frame_id": FRAME, "id": ident, "lifetime": {"sec": 0, "nsec": 0},
                "frame_locked": True, "metadata": [], "spheres": sphs, "cylinders": cyls, "cubes": cubes,
                "arrows": [], "lines": [], "texts": [], "triangles": [], "models": []}

    def _scene(self, doc: dict[str, Any], t_ns: int) -> dict[str, Any] | None:
        n = self.arm.n
        q = _vec(doc, "q", n)
        if q is None:
            return None
        running = doc.get("state") in ("running", "ready")
        ents = [self._arm_entity("arm", q, _color(0.2, 0.45, 0.9) if running else _color(0.85, 0.3, 0.25), t_ns)]
        q_ref = _vec(doc, "q_ref", n)
        if q_ref is not None:
            ents.append(self._arm_entity("reference", q_ref, _color(0.3, 0.85, 0.4, 0.25), t_ns))
        ents.append(self._bodies(t_ns))
        return {"deletions": [], "entities": ents}

    def _bodies(self, t_ns: int) -> dict[str, Any]:
        """The demo's simulated hand/forearm (its truth channel); an empty entity when there is none."""
        cyls: list[dict[str, Any]] = []
        sphs: list[dict[str, Any]] = []
        texts: list[dict[str, Any]] = []
        color = _color(0.95, 0.6, 0.2, 0.8)
        for b in (self.truth or {}).get("bodies") or []:
            try:
                x, y = (float(v) for v in b["pos"])
                r = float(b["radius"])
                if b.get("kind") == "capsule":
                    h, a = float(b.get("half_length", 0.0)), float(b.get("angle", 0.0))
                    c, s = capsule((x - h * math.cos(a), y - h * math.sin(a)), (x + h * math.cos(a),
                                   y + h * math.sin(a)), r, color)
                    cyls += c
                    sphs += s
                else:
                    sphs.append({"pose": _pose(x, y), "size": {"x": 2 * r, "y": 2 * r, "z": 2 * r}, "color": color})
                texts.append({"pose": _pose(x, y + r + 0.03), "billboard": True, "font_size": 14.0,
                              "scale_invariant": True, "color": _color(1, 1, 1), "text": str(b.get("region", ""))})
            except (KeyError, TypeError, ValueError):
                continue
        return {"timestamp": _stamp(t_ns), "frame_id": FRAME, "id": "bodies", "lifetime": {"sec": 0, "nsec": 0},
                "frame_locked": True, "metadata": [], "spheres": sphs, "cylinders": cyls, "cubes": [], "arrows": [],
                "lines": [], "texts": texts, "triangles": [], "models": []}

    def _safety(self, doc: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {"t": doc.get("t"), "state": doc.get("state")}
        f_r = _vec(doc, "f_r")
        if f_r is not None:
            out["f_r"] = [float(x) for x in f_r]
            out["f_r_norm_nm"] = float(np.linalg.norm(f_r))
        st = _vec(doc, "stiffness_pct")
        if st is not None:
            out["stiffness_pct"] = [float(x) for x in st]
            out["stiffness_min_pct"] = float(st.min())
        for k in ("min_distance_m", "vision_stale", "speed_scale", "policy"):
            if k in doc:
                out[k] = doc[k]
        for k, v in doc.items():
            if any(w in k for w in SAFETY_WORDS) and k not in out:
                out[k] = v
        if self.truth is not None:  # the simulation's true clearance and contact force, when a demo sends them
            out["truth_clearance_m"] = self.truth.get("clearance_m")
            peaks = [v for v in (self.truth.get("force_peak_n") or {}).values() if isinstance(v, (int, float))]
            out["truth_contact_force_n"] = max(peaks) if peaks else None
        return out

    def _changes(self, doc: dict[str, Any], t_ns: int) -> list[Message]:
        """Log lines for watched fields that changed (and for contact/fallback fields of newer controllers)."""
        names = [*WATCHED, *(k for k in doc if any(w in k for w in ("contact", "fallback")))]
        changed = []
        for k in names:
            if k not in doc:
                continue
            v = doc[k]
            if isinstance(v, float):
                continue  # a continuous value is a plot, not a log line
            if k not in self._watched or self._watched[k] != v:
                changed.append(k)
                self._watched[k] = v
        if not changed:
            return []
        if "state" in changed or "reason" in changed:
            st = str(doc.get("state", "?"))
            level = ERROR if st == "fault" else WARNING if st == "safe_stop" else INFO
            msg = f"supervisor {st}" + (f": {doc['reason']}" if doc.get("reason") else "")
            rest = [k for k in changed if k not in ("state", "reason")]
        else:
            level, msg, rest = INFO, "", changed
        if rest:
            more = ", ".join(f"{k} = {json.dumps(doc[k])}" for k in rest)
            msg = f"{msg}; {more}" if msg else more
            if any(k == "vision_stale" and doc[k] for k in rest) or any("contact" in k and doc[k] for k in rest):
                level = max(level, WARNING)
        return [self._log(t_ns, level, msg)]

    def _on_reply(self, doc: Any, t_ns: int) -> list[Message]:
        if not isinstance(doc, dict):
            return []
        ok = bool(doc.get("ok"))
        msg = f"command {doc.get('op')} " + ("accepted" if ok else f"refused: {doc.get('reason', '')}")
        return [self._log(t_ns, INFO if ok else WARNING, msg)]

    def _log(self, t_ns: int, level: int, message: str) -> Message:
        return (SUPERVISOR, SCHEMAS[SUPERVISOR], {"timestamp": _stamp(t_ns), "level": level, "message": message,
                                                  "name": "supervisor", "file": "", "line": 0})

    # ------------------------------------------------------------------ C-obstacle slice
    def _cells(self, q: np.ndarray, shape: tuple[int, ...]) -> list[int]:
        lim = np.asarray(self.cfg.robot.joint_limit_rad, dtype=float)[: len(shape)]
        frac = (q[: len(shape)] + lim) / (2.0 * lim)
        return [int(min(max(math.floor(f * n), 0), n - 1)) for f, n in zip(frac, shape, strict=True)]

    def _q_cell_changed(self, doc: dict[str, Any]) -> bool:
        q = _vec(doc, "q", self.arm.n)
        pic = self.picture
        if q is None or pic is None or pic.occupied.ndim < 2:
            return False
        cells = tuple(self._cells(q, pic.occupied.shape))
        if cells == getattr(self, "_last_cells", None):
            return False
        self._last_cells = cells
        return True

    def _slice(self, t_ns: int) -> list[Message]:
        pic = self.picture
        if pic is None or pic.occupied.ndim < 2:
            return []
        occ, occl = pic.occupied, pic.occluded
        st = self.state or {}
        q = _vec(st, "q", self.arm.n)
        q_ref = _vec(st, "q_ref", self.arm.n)
        if occ.ndim == 3:
            k = self._cells(q, occ.shape)[2] if q is not None else occ.shape[2] // 2
            occ, occl = occ[:, :, k], occl[:, :, k]
        img = np.full((*occ.shape, 3), 40, dtype=np.uint8)
        img[occl] = (150, 150, 150)
        img[occ] = (220, 40, 40)
        for qq, col in ((q_ref, (60, 220, 90)), (q, (40, 220, 230))):
            if qq is not None:
                i, j = self._cells(qq, occ.shape)[:2]
                img[i, j] = col
        img = img[::-1]  # q1 upwards (row 0 at the top is the highest q1)
        img = np.repeat(np.repeat(img, SLICE_PX, axis=0), SLICE_PX, axis=1)
        h, w = img.shape[:2]
        return [(SLICE, SCHEMAS[SLICE], {"timestamp": _stamp(t_ns), "frame_id": "cspace_q1_q2", "width": w,
                                         "height": h, "encoding": "rgb8", "step": 3 * w,
                                         "data": base64.b64encode(img.tobytes()).decode()})]

    # ------------------------------------------------------------------ depth → points
    def _points(self, payload: bytes, t_ns: int) -> list[Message]:
        from drivers.camera.wire import decode_frame

        if self._points_next_ns is not None and t_ns < self._points_next_ns:
            return []
        frame, _why = decode_frame(payload)
        if frame is None:
            self.skipped += 1
            return []
        cam = self._camera_for(frame.counts.shape)
        if cam is None:
            return []
        self._points_next_ns = t_ns + self._points_period_ns
        if self._rays is None:
            self._rays = cam.ray_dirs().reshape(-1, 3)
        depth = frame.counts.reshape(-1).astype(np.float64) * frame.depth_unit_m
        pts = cam.position + self._rays * depth[:, None]  # PinholeCamera.back_project, rays computed once
        valid = frame.counts.reshape(-1) > 0
        near = np.linalg.norm(pts[:, :2] - self.arm.base, axis=1) < 1.5 * self.arm.reach
        pts = pts[valid & near]
        if len(pts) > self.max_points:
            pts = pts[:: int(math.ceil(len(pts) / self.max_points))]
        dist = np.linalg.norm(pts[:, :2] - self.arm.base, axis=1)
        data = np.column_stack([pts, dist]).astype("<f4")
        fields = [{"name": n, "offset": 4 * i, "type": 7} for i, n in enumerate(("x", "y", "z", "distance"))]
        return [(POINTS, SCHEMAS[POINTS], {
            "timestamp": _stamp(int(round(frame.stamp * 1e6)) * 1000), "frame_id": FRAME, "pose": _pose(0, 0),
            "point_stride": 16, "fields": fields, "data": base64.b64encode(data.tobytes()).decode()})]

    def _camera_for(self, shape: tuple[int, ...]) -> Any:
        """The configured camera geometry, if the frames have its size (else a reason, said once)."""
        from controller.perception.camera_model import PinholeCamera

        if self._camera is None and self._camera_problem is None:
            self._camera = PinholeCamera.from_config(self.cfg.camera)
        if self._camera is not None and (self._camera.height, self._camera.width) != tuple(shape):
            self._camera_problem = (f"depth frames are {shape[1]}x{shape[0]} but camera.width/height are "
                                    f"{self._camera.width}x{self._camera.height}: no obstacle points")
            self._camera = None
            self._rays = None
        return self._camera

    @property
    def camera_problem(self) -> str | None:
        return self._camera_problem


def passthrough(key: str, payload: bytes) -> Message | None:
    """A telemetry JSON payload under its own key with the recorder's schema (Plot panels use the same
    paths live and in a recording: ``softarm/arm1/telemetry/state.f_r[0]``)."""
    try:
        doc = json.loads(payload)
    except (ValueError, UnicodeDecodeError):
        return None
    if not isinstance(doc, dict):
        return None
    schema = schema_for(key)
    if schema.get("title") == "foxglove.RawImage":
        return None
    return key, schema, doc
