"""The snapshot's body fields (issue 12): unknown by default, carried into telemetry/state as null."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from controller.perception.cobstacle import CObstacleSnapshot
from controller.service.telemetry import body_fields


def _snap(**kw: object) -> CObstacleSnapshot:
    ax = (np.linspace(-1, 1, 4),) * 3
    return dataclasses.replace(CObstacleSnapshot.empty(ax), **kw)  # type: ignore[arg-type]


def test_defaults_are_unknown() -> None:
    s = _snap()
    assert s.separation_m is None and s.approach_mps is None and s.nearest_link is None
    assert s.static_distance_m is None and s.dynamic_distance_m is None and s.tracks == ()
    f = body_fields(s)
    assert math.isnan(f["separation_m"]) and f["bodies"] == -1 and f["nearest_link"] == -1


def test_known_values_pass_through() -> None:
    f = body_fields(_snap(separation_m=0.4, approach_mps=1.2, nearest_link=2, bodies=1, static_distance_m=0.08))
    assert f == {"separation_m": 0.4, "approach_mps": 1.2, "nearest_link": 2, "bodies": 1,
                 "static_distance_m": 0.08, "dynamic_distance_m": f["dynamic_distance_m"], "scene": ""}
    assert body_fields(_snap(scene_status=("no_background", "background_refused")))["scene"] == \
        "no_background,background_refused"
    assert math.isnan(f["dynamic_distance_m"])
    # tracker ran, no body in view: separation inf (known), count 0
    f = body_fields(_snap(separation_m=math.inf, bodies=0))
    assert f["bodies"] == 0 and f["separation_m"] == math.inf
