"""Thread-CPU p50 (ms) of CObstacleMapper.update, bodies off, for the bench scenes at q0 (8 noisy frames, 60 updates).

Compare two versions of the code back to back (other load changes between runs)::

    git archive <commit> controller sim drivers | tar -x -C /tmp/old
    PYTHONPATH=/tmp/old .venv/bin/python benchmarks/mapper_cpu.py      # that commit
    .venv/bin/python benchmarks/mapper_cpu.py                           # this tree
"""
import json
import os
import time
from dataclasses import replace
from typing import Any

import numpy as np

from controller.config import load_config
from controller.control.arm_model import ArmModel
from controller.perception.mapper import CObstacleMapper
from controller.perception.precompute import build_index, geometry_from_config
from sim.scene.camera import SimDepthCamera
from sim.scene.shapes import preset


def main() -> None:
    out: dict[str, float] = {}
    for w, g in ((160, 32), (160, 64), (320, 32)):
        h = w * 3 // 4
        cfg = load_config()
        f = 140.0 * w / 160
        cam = replace(cfg.camera, width=w, height=h, fx_px=f, fy_px=f, cx_px=w / 2, cy_px=h / 2)
        per = cfg.perception
        kw: dict[str, Any] = {"grid": g}
        if hasattr(per, "bodies"):  # older versions have no bodies switch
            kw["bodies"] = False
        cfg = replace(cfg, camera=cam, perception=replace(per, **kw))
        geom, pc = geometry_from_config(cfg)
        m = CObstacleMapper(build_index(geom, pc), geom, pc, cfg.perception, cfg.camera)
        q = np.array([0.3, -0.4, 0.5])
        for scene in ("empty", "beside", "between"):
            sim = SimDepthCamera(cfg.camera, ArmModel.from_config(cfg.robot), preset(scene), seed=1)
            fr = [sim.render_metres(q).astype(np.float32) for _ in range(8)]
            m.update(fr[0], q)
            c = []
            for i in range(60):
                t = time.thread_time()
                m.update(fr[i % 8], q)
                c.append(1e3 * (time.thread_time() - t))
            out[f"{g}^3 {w}x{h} {scene}"] = round(float(np.percentile(c, 50)), 3)
    print(json.dumps({"cpu_ms_p50": out, "load_average": os.getloadavg()}))


if __name__ == "__main__":
    main()
