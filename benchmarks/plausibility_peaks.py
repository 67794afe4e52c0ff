"""The fastest joint motion the experiments produce, between encoder frames, against the bus-plausibility
limits (robot.max_joint_speed_radps; docs/faults.md "Plausibility on the bus").

    python benchmarks/plausibility_peaks.py hand fig11 table1 --json benchmarks/plausibility_peaks.json

Every ControllerService the experiment creates is watched; its ``bus_check`` keeps the peak |Δq|/dt per joint
and counts any fault. Prints one JSON document (and writes it with --json).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any


def run(which: str, out: Path) -> dict[str, Any]:
    import controller.service.service as svc_mod

    seen: list[Any] = []
    orig = svc_mod.ControllerService.__init__

    def init(self: Any, *a: Any, **kw: Any) -> None:
        orig(self, *a, **kw)
        seen.append(self)

    svc_mod.ControllerService.__init__ = init  # type: ignore[method-assign]
    t0 = time.time()
    try:
        if which == "table1":
            from sim.experiments.table1 import run_table1

            run_table1(out, plots=False)
        elif which == "hand":
            from sim.experiments.hand import run_hand_experiment

            run_hand_experiment(out, plots=False)
        elif which == "fig11":
            from sim.experiments.fig11 import run_fig11

            run_fig11(out, plots=False)
        else:
            raise SystemExit(f"unknown experiment {which!r}: hand, fig11 or table1")
    finally:
        svc_mod.ControllerService.__init__ = orig  # type: ignore[method-assign]
    peak = [0.0, 0.0, 0.0]
    faults: dict[str, int] = {}
    for s in seen:
        for j, v in enumerate(s.bus_check.peak_speed_radps):
            peak[j] = max(peak[j], v)
        for k, v in s.bus_check.faults.items():
            faults[k] = faults.get(k, 0) + v
    limits = list(seen[0].cfg.robot.max_joint_speed_radps) if seen else []
    return {"services": len(seen), "peak_speed_radps": [round(v, 3) for v in peak], "limits_radps": limits,
            "faults": faults, "wall_s": round(time.time() - t0, 1)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("experiments", nargs="+")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as td:
        doc = {w: run(w, Path(td) / w) for w in a.experiments}
    text = json.dumps(doc, indent=2)
    print(text)
    if a.json:
        Path(a.json).write_text(text + "\n")


if __name__ == "__main__":
    main()
