"""The scenario suite with one camera against the same seeds with two (docs/experiments.md "Two cameras").

Reads two finished ``softarm experiment suite`` output directories (their results.json), pairs the runs by
seed, method and policy, and writes the comparison: contacts, peak force and impulse in contact, minimum
clearance, targets reached, and the grey (hidden) share of the C-space per processed frame (mean and max
over each run). Writes benchmarks/suite_two_cameras.json and, with matplotlib, a figure.

    softarm experiment suite --out ONE --seeds N --methods md --policies CF-VST --workers 1
    softarm experiment suite --config config/examples/two_cameras.yaml --out TWO --seeds N \\
        --methods md --policies CF-VST --workers 1
    .venv/bin/python benchmarks/suite_two_cameras.py ONE TWO [--out benchmarks/suite_two_cameras.json]
        [--figure docs/figures/suite_two_cameras.png]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from pathlib import Path
from typing import Any


def _runs(d: Path) -> dict[tuple[int, str, str], dict[str, Any]]:
    doc = json.loads((d / "results.json").read_text())
    return {(int(r["seed"]), str(r["method"]), str(r["policy"])): r for r in doc["runs"]}


def _mean(xs: list[float]) -> float | None:
    return round(sum(xs) / len(xs), 4) if xs else None


def _side(runs: list[dict[str, Any]]) -> dict[str, Any]:
    contact = [r for r in runs if r["contact"]]
    reached = [r["time_to_target_s"] for r in runs if r["time_to_target_s"] is not None]
    clear = [float(r["min_clearance_m"]) for r in runs if math.isfinite(float(r["min_clearance_m"]))]
    return {
        "runs": len(runs), "contacts": len(contact),
        "peak_force_n_mean_in_contact": _mean([float(r["peak_force_n"]) for r in contact]),
        "peak_force_n_max": max((float(r["peak_force_n"]) for r in runs), default=0.0),
        "impulse_ns_mean_in_contact": _mean([float(r["impulse_ns"]) for r in contact]),
        "min_clearance_m_mean": _mean(clear),
        "reached": len(reached), "time_to_target_s_median": round(statistics.median(reached), 3) if reached else None,
        "grey_share_mean": _mean([float(r["grey_share_mean"]) for r in runs]),
        "grey_share_max": max((float(r["grey_share_max"]) for r in runs), default=0.0),
        "held_s_mean": _mean([float(r.get("held_s", 0.0)) for r in runs]),
    }


def compare(one: Path, two: Path) -> dict[str, Any]:
    a, b = _runs(one), _runs(two)
    keys = sorted(set(a) & set(b))
    if not keys:
        raise SystemExit(f"no common runs in {one} and {two}")
    pa, pb = [a[k] for k in keys], [b[k] for k in keys]
    both = sum(1 for x, y in zip(pa, pb, strict=True) if x["contact"] and y["contact"])
    return {
        "one_camera_dir": str(one), "two_cameras_dir": str(two), "paired_runs": len(keys),
        "seeds": sorted({k[0] for k in keys}),
        "one_camera": _side(pa), "two_cameras": _side(pb),
        "contact_in_both": both,
        "contact_only_one_camera": sum(1 for x, y in zip(pa, pb, strict=True) if x["contact"] and not y["contact"]),
        "contact_only_two_cameras": sum(1 for x, y in zip(pa, pb, strict=True) if y["contact"] and not x["contact"]),
        "per_run": [{"seed": k[0], "method": k[1], "policy": k[2],
                     "contact": [a[k]["contact"], b[k]["contact"]],
                     "peak_force_n": [round(float(a[k]["peak_force_n"]), 2), round(float(b[k]["peak_force_n"]), 2)],
                     "min_clearance_m": [round(float(a[k]["min_clearance_m"]), 4),
                                         round(float(b[k]["min_clearance_m"]), 4)],
                     "grey_share_mean": [round(float(a[k]["grey_share_mean"]), 5),
                                         round(float(b[k]["grey_share_mean"]), 5)],
                     "time_to_target_s": [a[k]["time_to_target_s"], b[k]["time_to_target_s"]]} for k in keys],
    }


def plot(doc: dict[str, Any], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = doc["per_run"]
    seeds = [r["seed"] for r in runs]
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for i, (lab, col) in enumerate((("one camera", "black"), ("two cameras", "tab:blue"))):
        ax[0].plot(seeds, [100 * r["grey_share_mean"][i] for r in runs], "o", ms=4, color=col, label=lab)
        ax[1].plot(seeds, [r["peak_force_n"][i] for r in runs], "o", ms=4, color=col, label=lab)
        ax[2].plot(seeds, [100 * r["min_clearance_m"][i] for r in runs], "o", ms=4, color=col, label=lab)
    ax[0].set_ylabel("grey C-space %\n(mean per run)")
    ax[1].set_ylabel("peak contact force N")
    ax[2].set_ylabel("min clearance cm")
    ax[2].set_xlabel("suite seed")
    ax[0].legend()
    one, two = doc["one_camera"], doc["two_cameras"]
    g1, g2 = 100 * (one["grey_share_mean"] or 0.0), 100 * (two["grey_share_mean"] or 0.0)
    ax[0].set_title(f"suite, same {doc['paired_runs']} runs: contacts {one['contacts']} -> {two['contacts']}, "
                    f"grey mean {g1:.2f} % -> {g2:.2f} %")
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("one", type=Path, help="suite output directory, one camera")
    ap.add_argument("two", type=Path, help="suite output directory, two cameras")
    ap.add_argument("--out", default="benchmarks/suite_two_cameras.json")
    ap.add_argument("--figure", default="docs/figures/suite_two_cameras.png")
    args = ap.parse_args()
    doc = compare(args.one, args.two)
    Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    plot(doc, Path(args.figure))
    s = {k: v for k, v in doc.items() if k != "per_run"}
    print(json.dumps(s, indent=1))


if __name__ == "__main__":
    main()
