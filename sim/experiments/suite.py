"""Randomised hand-approach scenario suite: per C-Force method x stiffness policy, how often is there contact,
how hard, within ISO/TS 15066 or not, and how long does the task take.

Each seed draws one approach (``draw_scenario``): body region (hand with forearm / forearm broadside), speed
0.2-2.0 m/s, the point it heads for (on the arm's path between the task's two configurations), the direction
it comes from, when it starts and how long it stays. Every method x policy runs the *same* approaches, so
the comparison is paired. Deterministic for a seed (plant, camera noise and scenario all derive from it):
a row is the same whichever executor ran it (``sim.experiments.executors``: a local process pool or Ray).
Rows are written to ``runs.jsonl`` as they finish and a re-started suite skips the runs already there
(``sim.experiments.run_store``); ``results.json`` / ``summary.md`` / ``suite.png`` are built from the rows at
the end, ordered by seed regardless of completion order.

With ``camera_kill_before_s`` every run is paired (``RunJob.kill_before_s``): the camera working, then the
same seed with the camera dying that long before the working run's closest approach (the vision-lost
fallback, issue 20); the summary then has a ``/camera-killed`` row per method/policy and ``camera_kill``
compares the pairs against the issue-20 target. With ``kill_camera`` as well, only that camera of a
multi-camera set-up dies in the twin (issue 18: the map degrades to the other cameras, not to blind); the
twin's rows are then ``/<name>-killed``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from controller.config import Config, load_config
from controller.config.schema import to_plain
from controller.control.arm_model import ArmModel
from sim.experiments.arm_common import write_json
from sim.experiments.executors import Executor, LocalExecutor, RunJob, RunKey
from sim.experiments.hand_scenario import POLICIES, HandScenario, start_clearance
from sim.experiments.progress import Progress
from sim.experiments.run_store import RunStore
from sim.runners.vision_lockstep import build_index, experiment_config

SPEED_RANGE = (0.2, 2.0)
#: the issue-20 target: hands up to this speed must not be touched at all with the camera killed
SLOW_HAND_MPS = 0.5
#: a killed run's peak counts as "above the camera-working run" only beyond the contact threshold (1 N)
WORSE_MARGIN_N = 1.0


#: a drawn body must start at least this far (surface to surface) from the arm at the task's start pose: a
#: person walks up to the arm, they do not materialise inside it (docs/experiments.md)
MIN_START_CLEARANCE_M = 0.05
#: draws per seed before giving up (8 of seeds 0-99 and 22 of 0-199 draw again, none more than a few times)
MAX_DRAWS = 50


def draw_scenario(seed: int, arm: ArmModel, base: HandScenario | None = None) -> HandScenario:
    """One approach from ``seed``: where on the arm's path, from which direction, how fast, when, which body.
    A draw whose body would start within :data:`MIN_START_CLEARANCE_M` of the arm (overlapping it, before the
    controller has run a cycle) is rejected and drawn again from the same generator, so every other seed keeps
    the approach it always had."""
    base = base or HandScenario(t_move_s=0.4, duration_s=5.0)
    rng = np.random.default_rng(seed)
    for _ in range(MAX_DRAWS):
        sc = _draw(rng, seed, arm, base)
        if start_clearance(arm, sc) >= MIN_START_CLEARANCE_M:
            return sc
    raise RuntimeError(f"seed {seed}: no approach starting clear of the arm in {MAX_DRAWS} draws")


def _draw(rng: np.random.Generator, seed: int, arm: ArmModel, base: HandScenario) -> HandScenario:
    qa, qb = np.asarray(base.q_a), np.asarray(base.q_b)
    s = rng.uniform(0.25, 0.75)
    q = qa + s * (qb - qa)
    p = arm.joint_positions(q)
    link = int(rng.integers(1, 3))  # links 2 and 3: the ones a hand meets in the workspace
    u = rng.uniform(0.3, 0.9)
    aim = p[link] + u * (p[link + 1] - p[link])
    ang = rng.uniform(-math.pi, math.pi)
    d = np.array([math.cos(ang), math.sin(ang)])
    start = aim - d * 0.55
    if start[1] < 0.02:  # keep it out of the table: come from above instead
        d[1] = -abs(d[1])
        start = aim - d * 0.55
    speed = float(rng.uniform(*SPEED_RANGE))
    region = "hand" if rng.random() < 0.7 else "forearm"
    return HandScenario(q_a=base.q_a, q_b=base.q_b, t_move_s=base.t_move_s, hand_from=(float(start[0]),
                        float(start[1])), hand_to=(float(aim[0]), float(aim[1])), speed_mps=speed,
                        t_enter_s=float(rng.uniform(0.0, 1.6)), dwell_s=float(rng.uniform(0.5, 1.5)), region=region,
                        duration_s=base.duration_s, seed=seed)


def _key(r: dict[str, Any]) -> str:
    base = f"{r['method']}/{r['policy']}"
    return base if r.get("condition", "camera") == "camera" else f"{base}/{r['condition']}"


def with_killed(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows plus, for each row that carries one, its camera-killed twin as a row of its own."""
    out = list(rows)
    for r in rows:
        k = r.get("camera_killed")
        if k is not None:
            out.append({"seed": r["seed"], "method": r["method"], "policy": r["policy"],
                        "condition": f"{k['camera_kill_name']}-killed" if k.get("camera_kill_name")
                        else "camera-killed", **k})
    return out


def compare_kill(rows: list[dict[str, Any]], speeds: Mapping[int, float]) -> dict[str, Any]:
    """Camera-killed vs camera-working, paired by seed/method/policy: the issue-20 target as measured."""
    out: dict[str, Any] = {}
    for w in rows:
        r = w.get("camera_killed")
        if r is None:
            continue
        v = float(speeds[w["seed"]])
        d = out.setdefault(f"{w['method']}/{w['policy']}", {
            "pairs": 0, "worse": [], "slow_pairs": 0, "slow_contacts": [], "contacts_working": 0,
            "contacts_killed": 0, "reached_killed": 0, "peak_killed_n_max": 0.0, "held_s_median": None,
            "_held": []})
        d["pairs"] += 1
        d["contacts_working"] += bool(w["contact"])
        d["contacts_killed"] += bool(r["contact"])
        d["reached_killed"] += r["time_to_target_s"] is not None
        d["peak_killed_n_max"] = max(d["peak_killed_n_max"], float(r["peak_force_n"]))
        d["_held"].append(float(r.get("held_s", 0.0)))
        if r["peak_force_n"] > w["peak_force_n"] + WORSE_MARGIN_N:
            d["worse"].append({"seed": w["seed"], "speed_mps": round(v, 3),
                               "peak_killed_n": round(r["peak_force_n"], 2),
                               "peak_working_n": round(w["peak_force_n"], 2)})
        if v <= SLOW_HAND_MPS:
            d["slow_pairs"] += 1
            if r["contact"]:
                d["slow_contacts"].append({"seed": w["seed"], "speed_mps": round(v, 3),
                                           "peak_killed_n": round(r["peak_force_n"], 2)})
    for d in out.values():
        d["held_s_median"] = float(np.median(d.pop("_held"))) if d["pairs"] else None
        d["target_met"] = not d["worse"] and not d["slow_contacts"]
    return out


def run_key(r: dict[str, Any]) -> str:
    """``method/policy`` for the paper's avoidance alone, ``method/policy+safety`` with a safety layer."""
    safety = r.get("safety", "paper")
    return f"{r['method']}/{r['policy']}" + ("" if safety == "paper" else f"+{safety}")


SPEED_BINS = ((0.0, 0.5), (0.5, 1.0), (1.0, math.inf))


def _quasi_static_peak(r: dict[str, Any]) -> float:
    return max((v["quasi_static_peak_n"] for v in r["iso"].values()), default=0.0)


def summarise(rows: list[dict[str, Any]], speeds: dict[int, float] | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in sorted({_key(r) for r in rows}):
        rs = [r for r in rows if _key(r) == key]
        hit = [r for r in rs if r["contact"]]
        ttt = [r["time_to_target_s"] for r in rs if r["time_to_target_s"] is not None]
        out[key] = {
            "runs": len(rs),
            "share_no_contact": sum(not r["contact"] for r in rs) / len(rs),
            "contacts": len(hit),
            "peak_force_n_mean_in_contact": float(np.mean([r["peak_force_n"] for r in hit])) if hit else None,
            "peak_force_n_max": max((r["peak_force_n"] for r in hit), default=0.0),
            "impulse_ns_mean_in_contact": float(np.mean([r["impulse_ns"] for r in hit])) if hit else None,
            "share_within_iso": sum(r["within_iso"] for r in rs) / len(rs),
            "share_reached": len(ttt) / len(rs),
            "time_to_target_s_median": float(np.median(ttt)) if ttt else None,
        }
    return out


#: keys ``hand_config`` / ``policy_for`` set for every run, whatever the ``--config`` file says
HAND_CONFIG_KEYS = ("cforce.method", "cforce.ks", "cforce.max_force_nm", "cforce.taper", "control.cforce_damping",
                    "control.cforce_leash_rad", "stiffness.policy", "stiffness.min_pct", "stiffness.max_pct",
                    "stiffness.k2")


def ignored_config_keys(cfg: Config) -> list[str]:
    """Keys of ``cfg`` that differ from the defaults but that the suite sets itself (use ``--params``)."""
    default = Config()
    out = []
    for key in HAND_CONFIG_KEYS:
        sec, name = key.split(".")
        if getattr(getattr(cfg, sec), name) != getattr(getattr(default, sec), name):
            out.append(key)
    return out


def suite_jobs(scenarios: Sequence[HandScenario], methods: Sequence[str], policies: Sequence[str],
               params: Mapping[str, Any] | None = None, kill_before_s: float | None = None,
               kill_camera: str | None = None) -> list[RunJob]:
    """Every method x policy on every scenario (the same approaches: a paired comparison)."""
    for p in policies:
        if p not in POLICIES:
            raise ValueError(f"unknown stiffness policy {p!r}; known: {', '.join(POLICIES)}")
    frozen = tuple(sorted((params or {}).items()))
    return [RunJob(sc, m, p, frozen, kill_before_s, kill_camera)
            for sc in scenarios for m in methods for p in policies]


def run_suite(out_dir: Path, seeds: int, cfg: Config | None = None, *, first_seed: int = 0,
              methods: list[str] | None = None, policies: list[str] | None = None, grid: int = 24,
              workers: int = 2, executor: Executor | None = None, params: Mapping[str, Any] | None = None,
              duration_s: float = 5.0, fresh: bool = False, progress_out: TextIO | None = None,
              camera_kill_before_s: float | None = None, kill_camera: str | None = None) -> dict[str, Any]:
    """Run (or resume) the suite into ``out_dir``: rows go to ``runs.jsonl`` as they finish (``RunStore``);
    runs already there are not run again. ``executor``: where runs execute (default: a local pool of
    ``workers``); ``params``: dotted config keys over the hand experiments' settings; ``duration_s``: each
    scenario's length (5 s; the task move starts at 0.4 s); ``camera_kill_before_s``: pair every run with
    its camera-killed twin (module docstring); ``kill_camera``: the twin loses only this camera."""
    cfg = experiment_config(cfg or load_config(), grid=grid)
    if kill_camera is not None:
        names = [c.name for c in cfg.cameras]
        if camera_kill_before_s is None:
            raise ValueError("kill_camera needs camera_kill_before_s (when, before the closest approach, it dies)")
        if kill_camera not in names or len(names) < 2:
            raise ValueError(f"kill_camera {kill_camera!r}: the configuration has the cameras {', '.join(names)}; "
                             "killing one needs at least two and a name among them")
    methods = methods or ["md", "pd"]
    policies = policies or list(POLICIES)
    arm = ArmModel.from_config(cfg.robot)
    base = HandScenario(t_move_s=0.4, duration_s=duration_s)
    scenarios = [draw_scenario(s, arm, base) for s in range(first_seed, first_seed + seeds)]
    jobs = suite_jobs(scenarios, methods, policies, params, camera_kill_before_s, kill_camera)
    header = {"experiment": "suite", "config": to_plain(cfg), "params": dict(sorted((params or {}).items())),
              "scenario_base": asdict(replace(base, seed=0))}
    if camera_kill_before_s is not None:  # a store of unpaired rows is not resumed into a paired suite
        header["camera_kill_before_s"] = camera_kill_before_s
    if kill_camera is not None:
        header["kill_camera"] = kill_camera
    store = RunStore(out_dir, header, fresh=fresh)
    todo = [j for j in jobs if j.key not in store.done()]
    own = executor is None
    ex = executor or LocalExecutor(workers)
    prog = Progress(len(jobs), len(jobs) - len(todo), out=progress_out) if progress_out is not None else None
    failed: dict[RunKey, str] = {}
    t0 = time.perf_counter()
    try:
        if todo:
            build_index(cfg)  # once, before the workers load it from the cache
            if prog:
                prog.show(force=True)
            for out in ex.run(cfg, todo):
                if out.ok and out.row is not None:
                    store.add(out.row)
                else:
                    failed[out.job.key] = out.error or "unknown error"
                    store.add_failure(out.job.key, failed[out.job.key])
                if prog:
                    prog.update(out.ok)
    finally:
        store.close()
        if own:
            ex.close()
    rows = store.select(j.key for j in jobs)
    doc = {"experiment": "suite", "seeds": [first_seed, first_seed + seeds], "grid": grid, "methods": methods,
           "policies": policies, "camera": {"rate_hz": cfg.camera.rate_hz, "latency_ms": cfg.camera.latency_ms},
           "duration_s": duration_s, "params": header["params"],
           "summary": summarise(with_killed(rows)), "scenarios": [asdict(s) for s in scenarios], "runs": rows,
           "failed": [{"seed": k[0], "method": k[1], "policy": k[2], "error": e} for k, e in sorted(failed.items())],
           "resumed_runs": len(jobs) - len(todo), "wall_s": round(time.perf_counter() - t0, 1),
           "executor": ex.name, "slots": ex.slots, "camera_kill_before_s": camera_kill_before_s,
           "kill_camera": kill_camera}
    if camera_kill_before_s is not None:
        doc["camera_kill"] = compare_kill(rows, {s.seed: s.speed_mps for s in scenarios})
    if rows:
        plot_suite(doc, out_dir / "suite.png")
        doc["figures"] = ["suite.png"]
    write_json(out_dir / "results.json", doc)
    (out_dir / "summary.md").write_text(summary_markdown(doc), encoding="utf-8")
    return doc


def plot_suite(doc: dict[str, Any], out: Path) -> None:
    """Per method/policy: shares (no contact, within ISO, reached) and, per run, peak force vs hand speed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summ = doc["summary"]
    names = list(summ)
    speeds = {s["seed"]: s["speed_mps"] for s in doc["scenarios"]}
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 4.8), width_ratios=[1, 1.3])
    x = np.arange(len(names))
    w = 0.27
    for k, (key, label, c) in enumerate([("share_no_contact", "no contact", "tab:green"),
                                         ("share_within_iso", "within ISO/TS 15066", "tab:blue"),
                                         ("share_reached", "target reached", "0.5")]):
        ax.bar(x + (k - 1) * w, [100 * summ[n][key] for n in names], w, label=label, color=c)
    ax.set_xticks(x, names, rotation=20, fontsize=8)
    ax.set_ylabel("% of runs")
    ax.set_ylim(0, 122)  # headroom: the legend sits above the bars, never over them
    ax.set_yticks(range(0, 101, 20))
    ax.legend(fontsize=8, loc="upper center", ncol=3, frameon=False)
    ax.grid(True, axis="y", lw=0.3)
    ax.set_title(f"{len(speeds)} seeded hand approaches")
    cmap = plt.get_cmap("tab10")
    for i, n in enumerate(names):
        rs = [r for r in with_killed(doc["runs"]) if _key(r) == n and r["contact"]]
        ax2.scatter([speeds[r["seed"]] for r in rs], [r["peak_force_n"] for r in rs], s=14, color=cmap(i),
                    label=f"{n} ({len(rs)} contacts)", alpha=0.7)
    ax2.axhline(280, color="red", lw=0.8, ls="--")
    ax2.text(0.01, 285, "hand transient limit 280 N", color="red", fontsize=7, transform=ax2.get_yaxis_transform())
    pad = 0.04 * (SPEED_RANGE[1] - SPEED_RANGE[0])  # the end bins' markers inside the axes
    ax2.set_xlim(SPEED_RANGE[0] - pad, SPEED_RANGE[1] + pad)
    ax2.set_ylim(bottom=0)
    ax2.set_xlabel("hand speed (m/s)")
    ax2.set_ylabel("peak contact force (N), runs with contact")
    ax2.grid(True, lw=0.3)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def summary_markdown(doc: dict[str, Any]) -> str:
    def f(v: Any, nd: int = 1) -> str:
        return "-" if v is None else f"{v:.{nd}f}"

    lines = [f"# Hand-approach suite: seeds {doc['seeds'][0]}..{doc['seeds'][1] - 1}, grid {doc['grid']}^3, "
             f"camera {doc['camera']['rate_hz']} Hz / {doc['camera']['latency_ms']} ms\n",
             "| method/policy | no contact | contacts | peak N (mean / max) | impulse N s (mean) | within ISO "
             "| reached | time to target s (median) |", "|---|---|---|---|---|---|---|---|"]
    for k, s in doc["summary"].items():
        lines.append(f"| {k} | {100 * s['share_no_contact']:.0f} % | {s['contacts']} | "
                     f"{f(s['peak_force_n_mean_in_contact'])} / {f(s['peak_force_n_max'])} | "
                     f"{f(s['impulse_ns_mean_in_contact'], 2)} | {100 * s['share_within_iso']:.0f} % | "
                     f"{100 * s['share_reached']:.0f} % | {f(s['time_to_target_s_median'], 2)} |")
    kill = doc.get("camera_kill")
    if kill:
        who = f"Camera {doc['kill_camera']} (only)" if doc.get("kill_camera") else "Camera"
        lines += ["", f"{who} killed {doc['camera_kill_before_s']} s before the camera-working run's closest "
                  "approach (paired by seed):", "",
                  "| method/policy | pairs | contacts working / killed | killed peak > working peak + 1 N "
                  f"| contacts, hands <= {SLOW_HAND_MPS} m/s, killed | killed runs reaching the target "
                  "| held s (median) | target |", "|---|---|---|---|---|---|---|---|"]
        for k, d in kill.items():
            worse = ", ".join(f"seed {w['seed']} ({w['speed_mps']} m/s: {w['peak_killed_n']} vs "
                              f"{w['peak_working_n']} N)" for w in d["worse"]) or "none"
            slow = ", ".join(f"seed {w['seed']} ({w['speed_mps']} m/s, {w['peak_killed_n']} N)"
                             for w in d["slow_contacts"]) or "none"
            lines.append(f"| {k} | {d['pairs']} | {d['contacts_working']} / {d['contacts_killed']} | "
                         f"{len(d['worse'])}: {worse} | {len(d['slow_contacts'])} of {d['slow_pairs']}: {slow} | "
                         f"{d['reached_killed']} | {f(d['held_s_median'], 2)} | "
                         f"{'met' if d['target_met'] else 'NOT met'} |")
    if doc.get("failed"):
        lines.append(f"\n{len(doc['failed'])} run(s) failed (not in the table; tracebacks in failures.jsonl, "
                     "retried when the same command runs again): "
                     + ", ".join(f"{r['seed']}/{r['method']}/{r['policy']}" for r in doc["failed"]))
    return "\n".join(lines) + "\n"
