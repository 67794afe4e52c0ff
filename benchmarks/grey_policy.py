"""Cost of the grey-cell policy in task time (perception.grey_policy, docs/perception.md "Grey policy").

The hand experiment's scenarios (lock-step, simulated depth camera, 32^3, md C-Force, CF-VST) run once with
grey cells counted by the C-Force (``occupied``, the default) and once ignored (``ignore``, the paper), plus
a run with no hand at all, and two camera-only scenes (a person leaning between camera and arm, one standing
beside it): time to reach the target (null: not reached in the run), minimum clearance, contacts. Writes
benchmarks/grey_policy.json.

    .venv/bin/python benchmarks/grey_policy.py [--out benchmarks/grey_policy.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Any


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="benchmarks/grey_policy.json")
    ap.add_argument("--grid", type=int, default=32)
    args = ap.parse_args()
    from controller.config import load_config
    from sim.experiments.hand import CASES
    from sim.experiments.hand_scenario import run_hand
    from sim.runners.vision_lockstep import build_index, experiment_config
    from sim.scene.shapes import person_beside, person_between

    base = experiment_config(load_config(), grid=args.grid)
    index = build_index(base)
    cases = dict(CASES)
    first = next(iter(CASES.values()))
    away = replace(first, hand_from=(3.0, 0.48), hand_to=(2.9, 0.48))  # the hand far outside the cell
    cases["no_hand"] = away
    # camera-only scenes (no physics): a person leaning between camera and arm (the workspace hidden: grey)
    # and one standing beside the arm, torso 32 cm deep
    extra = {"between": person_between(), "beside": person_beside()[:2]}
    out: dict[str, Any] = {"grid": args.grid, "method": "md", "policy": "CF-VST", "load_before": os.getloadavg(),
                           "cases": {}}
    for name in [*cases, *extra]:
        sc = cases.get(name, away)
        row: dict[str, Any] = {}
        for grey in ("occupied", "ignore"):
            cfg = replace(base, perception=replace(base.perception, grey_policy=grey))
            t0 = time.perf_counter()
            m = run_hand(cfg, sc, "md", "CF-VST", index, keep_trace=False, camera_only=extra.get(name)).metrics
            row[grey] = {"time_to_target_s": m["time_to_target_s"], "min_clearance_m": round(m["min_clearance_m"], 4),
                         "contact": m["contact"], "peak_force_n": round(m["peak_force_n"], 1),
                         "wall_s": round(time.perf_counter() - t0, 1)}
            print(name, grey, row[grey], flush=True)
        out["cases"][name] = row
    out["load_after"] = os.getloadavg()
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
