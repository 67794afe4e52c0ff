"""Table I with the contact detector on, on the nominal and on perturbed plants (docs/experiments.md).

For each plant of :data:`sim.plant.perturb.TABLE1_PERTURBATIONS` (link masses +-20 %, muscle force +-15 %,
valve lag x0.7 / x1.5, camera latency 90 ms, two combinations; the controller's model nominal, as on a real
robot) the whole Table I runs with the detector and its reaction on: the free step runs must raise no
detection, and the six orderings (``table1.orderings``) are reported per plant strictly as measured.
Output: ``OUT/<plant>/`` (each Table I), ``OUT/perturbed.json``, ``OUT/perturbed.md``, ``OUT/perturbed.png``.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from controller.config import Config
from sim.experiments.arm_common import write_json
from sim.experiments.table1 import STRATEGIES, Table1Task, run_table1
from sim.plant.perturb import TABLE1_PERTURBATIONS, Perturbation


def _slug(name: str) -> str:
    """A directory name per plant; + and - kept apart ("mass+20" and "mass-20" are two plants)."""
    return re.sub(r"[^a-z0-9]+", "_", name.lower().replace("+", "p").replace("-", "m")).strip("_")


def run_table1_perturbed(out_dir: Path, cfg: Config | None = None, task: Table1Task | None = None,
                         plants: Sequence[Perturbation] = TABLE1_PERTURBATIONS, detector: bool = True,
                         progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every plant's Table I (no plots), then one summary across them."""
    t_wall = time.perf_counter()
    rows: dict[str, Any] = {}
    for p in plants:
        doc = run_table1(out_dir / _slug(p.name), cfg, task, plots=False, detector=detector, perturb=p)
        st = doc["strategies"]
        rows[p.name] = {
            "orderings": doc["orderings"],
            "orderings_held": sum(doc["orderings"].values()),
            "detections_free_runs": sum(int(m["detections_free_run"]) for m in st.values()),
            "detection_delay_contact_ms": {k: None if m["detection_delay_contact_s"] is None
                                           else 1e3 * m["detection_delay_contact_s"] for k, m in st.items()},
            "peak_force_n": {k: m["peak_force_n"] for k, m in st.items()},
            "overshoot_pct": {k: m["overshoot_pct"] for k, m in st.items()},
            "impulse_3s_ns": {k: m["impulse_3s_ns"] for k, m in st.items()},
        }
        if progress:
            r = rows[p.name]
            progress(f"{p.name:40s} orderings {r['orderings_held']}/{len(r['orderings'])}  free-run detections "
                     f"{r['detections_free_runs']}  ({doc['wall_s']} s)")
    summary = {"experiment": "table1_perturbed", "detector": detector, "plants": rows,
               "all_orderings_held": sum(all(r["orderings"].values()) for r in rows.values()),
               "detections_free_runs": sum(r["detections_free_runs"] for r in rows.values()),
               "wall_s": round(time.perf_counter() - t_wall, 1)}
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "perturbed.json", summary)
    (out_dir / "perturbed.md").write_text(perturbed_markdown(summary), encoding="utf-8")
    plot_perturbed(summary, out_dir / "perturbed.png")
    return summary


def perturbed_markdown(doc: dict[str, Any]) -> str:
    plants = doc["plants"]
    names = next(iter(plants.values()))["orderings"].keys() if plants else []
    head = "| plant | " + " | ".join(names) + " | free-run detections | peaks MAX / MIN / V-VST / CF-VSTa / CF-VSTb N |"
    lines = [head, "|---|" + "---|" * (len(names) + 2)]
    for p, r in plants.items():
        cells = ["yes" if r["orderings"][n] else "**no**" for n in names]
        peaks = " / ".join(f"{r['peak_force_n'][s]:.1f}" for s in STRATEGIES)
        lines.append(f"| {p} | " + " | ".join(cells) + f" | {r['detections_free_runs']} | {peaks} |")
    lines.append("")
    lines.append(f"All six orderings held on {doc['all_orderings_held']} of {len(plants)} plants; detections in the "
                 f"free step runs: {doc['detections_free_runs']} (over {len(plants) * len(STRATEGIES)} runs).")
    return "\n".join(lines) + "\n"


def plot_perturbed(doc: dict[str, Any], out: Path) -> None:
    """Per plant: each strategy's peak force relative to MAX's (the ordering that turns on ~1 %)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plants = list(doc["plants"])
    fig, ax = plt.subplots(figsize=(9, 4.2))
    w = 0.8 / len(STRATEGIES)
    for k, s in enumerate(STRATEGIES):
        ys = [100.0 * (doc["plants"][p]["peak_force_n"][s] / doc["plants"][p]["peak_force_n"]["MAX"] - 1.0)
              for p in plants]
        ax.bar([i + (k - (len(STRATEGIES) - 1) / 2) * w for i in range(len(plants))], ys, w, label=s)
    ax.axhline(0.0, color="black", lw=0.6)
    ax.set_xticks(range(len(plants)), plants, rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("peak force vs MAX (%)")
    ax.set_title("Table I on perturbed plants (detector on): peak force relative to MAX")
    ax.legend(fontsize=7)
    ax.grid(True, axis="y", lw=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
