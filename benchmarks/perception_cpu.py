"""Thread-CPU per depth frame of the perception worker's whole per-frame path, and per stage (ms, p50).

What the perception process does per frame (``PerceptionWorker.process``: decode, admission, self-filter and
obstacle map, eq. 2, static scene + bodies + tracks, distance, pose monitor, publishing), in lock-step on
simulated frames at the service defaults (config/default.yaml: 160x120, 32^3, bodies on, no background).
Thread CPU, not wall time: on a loaded machine the wall time of a frame is mostly waiting for a core, the CPU
it needs is not (docs/perception.md "Cost per frame"). Stages are measured by wrapping the worker's and the
mapper's methods, so the same script measures an older tree too::

    git archive <commit> controller sim drivers | tar -x -C /tmp/old
    PYTHONPATH=/tmp/old .venv/bin/python benchmarks/perception_cpu.py --out /tmp/old.json   # that commit
    .venv/bin/python benchmarks/perception_cpu.py                                          # this tree

Cases: the 'beside' scene (what ``softarm bench loop --perception`` streams) with q as rendered, and with the
arm elsewhere (the loop's q is not the camera's: the real arm's pixels become obstacle); the 'hand' scene;
and 320x240. Writes benchmarks/perception_cpu.json.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.config import load_config
from controller.control.arm_model import ArmModel
from controller.perception.precompute import build_index, geometry_from_config
from controller.perception.worker import PerceptionWorker
from drivers.camera.wire import DepthFrame, encode_frame
from sim.scene.camera import SimDepthCamera
from sim.scene.shapes import preset

Q_CAMERA = np.array([0.3, -0.4, 0.5])  # softarm camera --source sim's default --q


def _wrap(obj: Any, name: str, acc: list[float]) -> None:
    f: Callable[..., Any] = getattr(obj, name)

    def timed(*a: Any, **k: Any) -> Any:
        t = time.thread_time()
        try:
            return f(*a, **k)
        finally:
            acc[-1] += time.thread_time() - t

    setattr(obj, name, timed)


def case(width: int, scene: str, q_arm: np.ndarray, frames: int) -> dict[str, float]:
    cfg = load_config()
    if width != cfg.camera.width:
        f = cfg.camera.fx_px * width / cfg.camera.width
        cfg = replace(cfg, camera=replace(cfg.camera, width=width, height=width * 3 // 4, fx_px=f, fy_px=f,
                                          cx_px=width / 2, cy_px=width * 3 / 8))
    geom, cam = geometry_from_config(cfg)
    wk = PerceptionWorker(cfg, q_source=lambda: q_arm, index=build_index(geom, cam))
    wk.warm_up()
    stages = {k: [0.0] for k in ("map", "eq2", "bodies", "distance", "pose")}
    m = wk.mapper
    _wrap(m, "obstacle_map", stages["map"])
    _wrap(m, "thresholds", stages["eq2"])
    _wrap(m, "mark", stages["eq2"])
    if m.bodies is not None:
        _wrap(m.bodies, "process", stages["bodies"])
    _wrap(m, "distance", stages["distance"])
    _wrap(wk.pose_monitor, "update", stages["pose"])
    sim = SimDepthCamera(cfg.camera, ArmModel.from_config(cfg.robot), preset(scene), seed=1)
    raw = [sim.render_counts(Q_CAMERA) for _ in range(8)]
    total: list[float] = []
    for i in range(frames + 5):
        for v in stages.values():
            v.append(0.0)
        buf = encode_frame(DepthFrame(cfg.camera.name, i + 1, time.time(), cfg.camera.depth_unit_m, raw[i % 8]))
        t = time.thread_time()
        wk.process(buf)
        total.append(time.thread_time() - t)
    out = {"frame": round(1e3 * float(np.percentile(total[5:], 50)), 3)}
    for k, v in stages.items():
        out[k] = round(1e3 * float(np.percentile(v[6:], 50)), 3)  # v[0] is the seed, then 5 warm frames
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--out", default="benchmarks/perception_cpu.json")
    args = ap.parse_args()
    load0 = os.getloadavg()
    cases = {
        "160x120 beside, q as rendered": (160, "beside", Q_CAMERA),
        "160x120 beside, arm elsewhere (q = 0)": (160, "beside", np.zeros(3)),
        "160x120 hand": (160, "hand", Q_CAMERA),
        "320x240 beside, q as rendered": (320, "beside", Q_CAMERA),
    }
    res = {name: case(w, s, q, args.frames) for name, (w, s, q) in cases.items()}
    doc = {"benchmark": "perception_cpu", "unit": "ms thread CPU per frame, p50",
           "command": "python benchmarks/perception_cpu.py", "frames": args.frames,
           "stages": "frame = all of PerceptionWorker.process; map = self-filter + obstacle map; eq2 = thresholds + "
                     "scan; bodies = static scene + bodies + tracks; distance; pose = pose monitor",
           "cases": res, "load_average_at_start": [round(x, 2) for x in load0],
           "load_average_at_end": [round(x, 2) for x in os.getloadavg()],
           "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    print(json.dumps(doc, indent=1))
    Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
