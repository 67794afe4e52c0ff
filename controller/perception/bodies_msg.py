"""The ``perception/bodies`` payload: the tracked bodies of one snapshot as strict JSON (docs/telemetry.md)."""

from __future__ import annotations

import json
import math
from typing import Any

from controller.perception.cobstacle import CObstacleSnapshot

VERSION = 1


def bodies_key(robot: str) -> str:
    return f"softarm/{robot}/perception/bodies"


def _f(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def _v(a: tuple[float, ...], nd: int = 4) -> list[float | None]:
    return [_f(x, nd) for x in a]


def bodies_doc(snap: CObstacleSnapshot, wall_stamp: float, camera: str) -> dict[str, Any]:
    """``wall_stamp``: the frame's capture time on the wall clock (s since the epoch)."""
    known = snap.separation_m is not None
    return {
        "v": VERSION, "seq": snap.seq, "stamp": round(wall_stamp, 6), "camera": camera,
        "separation_m": _f(snap.separation_m), "approach_mps": _f(snap.approach_mps, 3),
        "nearest_link": snap.nearest_link, "bodies": snap.bodies if known else None,
        "static_distance_m": _f(snap.static_distance_m), "dynamic_distance_m": _f(snap.dynamic_distance_m),
        "status": list(snap.scene_status),
        "tracks": [{"id": t.id, "position_m": _v(t.position), "velocity_mps": _v(t.velocity, 3),
                    "sigma_position_m": _f(t.sigma_pos_m), "sigma_velocity_mps": _f(t.sigma_vel_mps, 3),
                    "centroid_m": _v(t.centroid), "distance_m": _f(t.distance_m), "nearest_link": t.nearest_link,
                    "approach_mps": _f(t.approach_mps, 3), "approach_sigma_mps": _f(t.approach_sigma_mps, 3),
                    "body_velocity_mps": None if t.body_velocity is None else _v(t.body_velocity, 3),
                    "pixels": t.pixels, "age": t.age, "missed": t.missed}
                   for t in snap.tracks],
    }


def encode_bodies(snap: CObstacleSnapshot, wall_stamp: float, camera: str) -> bytes:
    return json.dumps(bodies_doc(snap, wall_stamp, camera), separators=(",", ":"), allow_nan=False).encode()


def decode_bodies(payload: bytes | str) -> dict[str, Any]:
    """Parse a bodies payload; ValueError on another version."""
    doc = json.loads(payload)
    if not isinstance(doc, dict) or doc.get("v") != VERSION:
        raise ValueError(f"unknown perception/bodies version {doc.get('v') if isinstance(doc, dict) else None!r}")
    return doc


def body_stats(snap: CObstacleSnapshot) -> dict[str, float]:
    """Worker stats entries (NaN: unknown; separation inf: no body in view)."""
    def f(x: float | None) -> float:
        return math.nan if x is None else float(x)

    return {"separation_m": f(snap.separation_m), "approach_mps": f(snap.approach_mps),
            "bodies": float(snap.bodies) if snap.separation_m is not None else math.nan,
            "static_distance_m": f(snap.static_distance_m), "dynamic_distance_m": f(snap.dynamic_distance_m),
            "background_ok": float(not any(x.startswith("background") or x == "no_background"
                                           for x in snap.scene_status))}
