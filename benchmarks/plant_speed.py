"""How much faster than real time the simulated SoftArm runs in lock-step with a controller.

Each control period does what the simulated boards do: three valve commands, one encoder read, three
pressure reads, then ``plant.step(period)``. Real-time factor = simulated seconds / wall seconds (best of
the repeats). Run: ``/tmp/venv/bin/python benchmarks/plant_speed.py [--json benchmarks/plant_speed.json]``.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.config import Config
from sim.plant.arm import SoftArmPlant


def lock_step(plant: SoftArmPlant, control_hz: float, seconds: float, lean: bool = False) -> float:
    """Run ``seconds`` of lock-step; ``lean``: setpoints that push the arm into the force plate."""
    period = 1.0 / control_hz
    push = None
    if lean:
        q = np.array([-0.6, 0.0, 0.0])
        cmd = plant.muscles.command(q, plant.arm.gravity_torque(q) + np.array([-3.0, 0.0, 0.0]), np.full(3, 5.0))
        push = [(float(a), float(b)) for a, b in zip(cmd.p_ag_bar, cmd.p_ant_bar, strict=True)]
    t0 = time.perf_counter()
    for k in range(round(seconds * control_hz)):
        s = math.sin(2.0 * k * period)
        for j in range(3):
            if push is None:
                plant.set_valve_command(j, 2.5 + 0.5 * s, 2.5 - 0.5 * s)
            else:
                plant.set_valve_command(j, *push[j])
        plant.read_encoders()
        for j in range(3):
            plant.read_pressures(j)
        plant.step(period)
    return seconds / (time.perf_counter() - t0)


def scenario(name: str, control_hz: float, physics_hz: float, seconds: float, repeats: int,
             lean: bool = False, **plant_kw: Any) -> dict[str, Any]:
    cfg = Config()
    cfg = replace(cfg, plant=replace(cfg.plant, physics_rate_hz=physics_hz))
    best, refined = 0.0, 0.0
    for _ in range(repeats):
        plant = SoftArmPlant(cfg, record_history=False, **plant_kw)
        best = max(best, lock_step(plant, control_hz, seconds, lean))
        refined = plant.refined_substeps / max(1, round(plant.physics_time * physics_hz))
    return {"name": name, "control_hz": control_hz, "physics_hz": physics_hz, "sim_seconds": seconds,
            "realtime_factor": round(best, 2), "refined_substep_fraction": round(refined, 3)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the figures as JSON")
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per repeat")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rows = [
        scenario("free arm", 500.0, 2000.0, args.seconds, args.repeats),
        scenario("free arm, 1 kHz control", 1000.0, 2000.0, args.seconds, args.repeats),
        scenario("force plate, no contact", 500.0, 2000.0, args.seconds, args.repeats, force_plate=True),
        scenario("impact on force plate, then resting on it", 500.0, 2000.0, args.seconds, args.repeats,
                 lean=True, force_plate=True, qd0=[-3.0, 0.0, 0.0]),
        scenario("free arm, physics 1 kHz", 500.0, 1000.0, args.seconds, args.repeats),
    ]
    for r in rows:
        print(f"{r['name']:45s} control {r['control_hz']:6.0f} Hz  physics {r['physics_hz']:6.0f} Hz  "
              f"{r['realtime_factor']:6.2f} x real time  (refined substeps {r['refined_substep_fraction']:.1%})")
    if args.json:
        out = {"benchmark": "plant_speed", "machine": platform.platform(), "python": platform.python_version(),
               "results": rows}
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
