"""The scenario suite once per safety variant (``softarm experiment suite --safety paper,detect,ssm,all``):
the same seeded approaches with the paper's avoidance alone, + contact detection/reaction, + SSM/PFL/pre-emptive
softening, and everything together, compared by hand-speed bin against the issue-13 targets (docs/experiments.md).

Each variant is an ordinary suite run into ``<out>/<variant>/`` (resumable, its own runs.jsonl / results.json)
with the variant's safety switches as ``--params`` keys (over any ``--params`` given); this module only adds
the comparison: ``safety.json``, ``safety.md`` and one plot, ``safety_bins.png``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sim.experiments.arm_common import write_json
from sim.experiments.hand_scenario import ISO, SAFETY_VARIANTS
from sim.experiments.suite import SPEED_BINS, run_suite

#: the issue-13 targets the comparison reports against (docs/experiments.md)
TARGET_SLOW_CONTACTS = 0          # hands <= 0.5 m/s
TARGET_MEDIUM_CONTACT_SHARE = 0.05  # 0.5-1.0 m/s
TARGET_WITHIN_ISO = 0.97
TARGET_REACHED = 0.80
TARGET_TIME_RATIO = 1.3


def variant_params(variant: str, params: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """``params`` with the safety switches of ``variant``; "paper" adds none (its rows are the plain suite's)."""
    if variant not in SAFETY_VARIANTS:
        raise ValueError(f"safety variant must be one of {', '.join(SAFETY_VARIANTS)}, got {variant!r}")
    out = dict(params or {})
    if variant != "paper":
        out.update({f"safety.{k}": v for k, v in SAFETY_VARIANTS[variant].items()})
    return out


def _bin_label(lo: float, hi: float) -> str:
    return f"<= {hi:g} m/s" if lo == 0.0 else (f"> {lo:g} m/s" if math.isinf(hi) else f"{lo:g}-{hi:g} m/s")


def quasi_static_over(row: Mapping[str, Any]) -> list[str]:
    """Body regions of ``row`` whose quasi-static peak is above the region's limit."""
    return [reg for reg, v in row.get("iso", {}).items() if v["quasi_static_peak_n"] > ISO[reg]["quasi_static_n"]]


def by_speed(rows: Sequence[Mapping[str, Any]], speeds: Mapping[int, float]) -> dict[str, Any]:
    """Per hand-speed bin (:data:`SPEED_BINS`): runs, contacts, within ISO/TS 15066, reached, median time."""
    out: dict[str, Any] = {}
    for lo, hi in SPEED_BINS:
        rs = [r for r in rows if lo < speeds[r["seed"]] <= hi or (lo == 0.0 and speeds[r["seed"]] <= hi)]
        ttt = [r["time_to_target_s"] for r in rs if r["time_to_target_s"] is not None]
        out[_bin_label(lo, hi)] = {
            "runs": len(rs), "contacts": sum(bool(r["contact"]) for r in rs),
            "contact_seeds": [r["seed"] for r in rs if r["contact"]],
            "within_iso": sum(bool(r["within_iso"]) for r in rs), "reached": len(ttt),
            "time_to_target_s_median": float(np.median(ttt)) if ttt else None}
    return out


def variant_summary(rows: Sequence[Mapping[str, Any]], speeds: Mapping[int, float]) -> dict[str, Any]:
    """One variant over all its rows: the shares the targets name, plus detection figures."""
    n = len(rows)
    ttt = [r["time_to_target_s"] for r in rows if r["time_to_target_s"] is not None]
    delays = [r["detection_delay_s"] for r in rows if r.get("detection_delay_s") is not None]
    qs = [{"seed": r["seed"], "regions": quasi_static_over(r)} for r in rows if quasi_static_over(r)]
    return {
        "runs": n, "contacts": sum(bool(r["contact"]) for r in rows),
        "share_within_iso": sum(bool(r["within_iso"]) for r in rows) / n if n else None,
        "share_reached": len(ttt) / n if n else None,
        "time_to_target_s_median": float(np.median(ttt)) if ttt else None,
        "peak_force_n_max": max((float(r["peak_force_n"]) for r in rows), default=0.0),
        "quasi_static_over_limit": qs,
        "detection_delay_ms_p95": float(np.percentile(delays, 95)) * 1e3 if delays else None,
        "detection_delays": len(delays),
        "detections_without_touch": sum(int(r.get("detections_without_touch", 0)) for r in rows),
        "by_speed": by_speed(rows, speeds),
    }


def targets(summ: Mapping[str, Any], baseline_median_s: float | None) -> dict[str, Any]:
    """Each issue-13 suite target for one variant: the measured value and met / not met."""
    bins = list(summ["by_speed"].values())
    slow, medium = bins[0], bins[1]
    med_share = medium["contacts"] / medium["runs"] if medium["runs"] else None
    ratio = (summ["time_to_target_s_median"] / baseline_median_s
             if summ["time_to_target_s_median"] is not None and baseline_median_s else None)
    return {
        "slow_no_contact": {"value": slow["contacts"], "met": slow["contacts"] <= TARGET_SLOW_CONTACTS},
        "medium_contact_share": {"value": med_share, "met": med_share is not None
                                 and med_share <= TARGET_MEDIUM_CONTACT_SHARE},
        "no_quasi_static_over_limit": {"value": len(summ["quasi_static_over_limit"]),
                                       "met": not summ["quasi_static_over_limit"]},
        "within_iso": {"value": summ["share_within_iso"],
                       "met": (summ["share_within_iso"] or 0.0) >= TARGET_WITHIN_ISO},
        "reached": {"value": summ["share_reached"], "met": (summ["share_reached"] or 0.0) >= TARGET_REACHED},
        "time_ratio_to_paper": {"value": ratio, "met": ratio is not None and ratio <= TARGET_TIME_RATIO},
    }


def compare(docs: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Per variant (suite results.json documents): :func:`variant_summary` and :func:`targets` against the
    paper variant's median time to target (when the paper variant ran)."""
    summ: dict[str, Any] = {}
    for v, doc in docs.items():
        speeds = {int(s["seed"]): float(s["speed_mps"]) for s in doc["scenarios"]}
        summ[v] = variant_summary(doc["runs"], speeds)
    base = summ.get("paper", {}).get("time_to_target_s_median")
    for v in summ:
        summ[v]["targets"] = targets(summ[v], base)
    return summ


def run_safety_suite(out_dir: Path, seeds: int, variants: Sequence[str], *, params: Mapping[str, Any] | None = None,
                     **suite_kw: Any) -> dict[str, Any]:
    """Run (or resume) the suite once per variant into ``out_dir/<variant>`` and compare them."""
    for v in variants:
        variant_params(v)  # refuse an unknown variant before anything runs
    docs = {v: run_suite(out_dir / v, seeds, params=variant_params(v, params), **suite_kw) for v in variants}
    doc = {"experiment": "suite-safety", "variants": list(variants), "seeds": seeds,
           "switches": {v: SAFETY_VARIANTS[v] for v in variants}, "compare": compare(docs),
           "figures": ["safety_bins.png"]}
    plot_bins(doc, out_dir / "safety_bins.png")
    write_json(out_dir / "safety.json", doc)
    (out_dir / "safety.md").write_text(markdown(doc), encoding="utf-8")
    return doc


def plot_bins(doc: Mapping[str, Any], out: Path) -> None:
    """One figure: per hand-speed bin and variant, the share of runs with contact, within ISO/TS 15066 and
    reaching the target (bars), with the run counts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    comp = doc["compare"]
    variants = list(comp)
    bins = list(next(iter(comp.values()))["by_speed"])
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), sharey=True)
    w = 0.8 / max(1, len(variants))
    cmap = plt.get_cmap("tab10")
    for ax, (key, title) in zip(axes, [("contacts", "runs with contact"), ("within_iso", "within ISO/TS 15066"),
                                       ("reached", "target reached")], strict=True):
        for i, v in enumerate(variants):
            vals = [100.0 * comp[v]["by_speed"][b][key] / max(1, comp[v]["by_speed"][b]["runs"]) for b in bins]
            x = np.arange(len(bins)) + (i - (len(variants) - 1) / 2) * w
            ax.bar(x, vals, w, label=v, color=cmap(i))
            for xi, val, b in zip(x, vals, bins, strict=True):
                ax.text(xi, val + 1, str(comp[v]["by_speed"][b][key]), ha="center", fontsize=6)
        ax.set_xticks(np.arange(len(bins)), [f"{b}\n({comp[variants[0]]['by_speed'][b]['runs']} runs)"
                                             for b in bins], fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.grid(True, axis="y", lw=0.3)
        ax.set_ylim(0, 110)
    axes[0].axhline(5, color="red", lw=0.8, ls="--")
    axes[0].set_ylabel("% of runs in the bin (count above the bar)")
    axes[1].axhline(97, color="red", lw=0.8, ls="--")
    axes[2].axhline(80, color="red", lw=0.8, ls="--")
    axes[0].legend(fontsize=8, title="safety variant", title_fontsize=8)
    fig.suptitle(f"{doc['seeds']} seeded hand approaches per variant (dashed: issue-13 targets)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def markdown(doc: Mapping[str, Any]) -> str:
    def pct(x: float | None) -> str:
        return "-" if x is None else f"{100 * x:.0f} %"

    def f(x: float | None, nd: int = 2) -> str:
        return "-" if x is None else f"{x:.{nd}f}"

    comp = doc["compare"]
    bins = list(next(iter(comp.values()))["by_speed"])
    lines = [f"# Hand-approach suite by safety variant ({doc['seeds']} seeds each)", "",
             "| variant | " + " | ".join(f"contacts {b}" for b in bins) + " | quasi-static > limit | within ISO "
             "| reached | median time s | p95 detection ms | detections without touch |",
             "|---" * (len(bins) + 7) + "|"]
    for v, s in comp.items():
        cells = [f"{s['by_speed'][b]['contacts']}/{s['by_speed'][b]['runs']}" for b in bins]
        qs = ", ".join(f"seed {x['seed']}" for x in s["quasi_static_over_limit"]) or "none"
        lines.append(f"| {v} | " + " | ".join(cells) + f" | {qs} | {pct(s['share_within_iso'])} | "
                     f"{pct(s['share_reached'])} | {f(s['time_to_target_s_median'])} | "
                     f"{f(s['detection_delay_ms_p95'], 1)} | {s['detections_without_touch']} |")
    lines += ["", "Targets (issue 13): hands <= 0.5 m/s no contact; 0.5-1.0 m/s <= 5 % with contact; no quasi-static "
              "force above the region's limit; >= 97 % within ISO/TS 15066; >= 80 % reached with median time "
              "<= 1.3x the paper variant's.", "",
              "| variant | " + " | ".join(next(iter(comp.values()))["targets"]) + " |",
              "|---" * (1 + len(next(iter(comp.values()))["targets"])) + "|"]
    for v, s in comp.items():
        cells = []
        for t in s["targets"].values():
            val = t["value"]
            txt = "-" if val is None else (f"{val:.2f}" if isinstance(val, float) else str(val))
            cells.append(f"{txt} ({'met' if t['met'] else 'NOT met'})")
        lines.append(f"| {v} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
