"""``softarm tune``: a multi-objective search over the safety parameters for the Pareto front of safety
against task time on the scenario suite's hand approaches (Optuna, the ``softarm[cluster]`` extra).

A trial sets the knobs of :data:`SPACE` (dotted config keys over the hand experiments' settings,
``hand_config``), runs every method x policy on the tuning seeds through an executor (local pool or Ray) and
reports four objectives (:func:`objectives`): the share of runs with contact, the share within ISO/TS
15066, the mean peak contact force over all runs, and the mean task time. The study lives in a database
(SQLite in the output directory by default, any SQLAlchemy URL for many workers on many machines): a
stopped study resumes, several ``softarm tune`` processes can share one, and ``--report`` draws the front
while it runs. The first trial of a new study is today's hand-tuned setting, so the front is read against it.

Tuning seeds start at 1000 by default, apart from the suite's 0..: the chosen point can then be checked on
seeds it was not chosen on (``softarm experiment suite --config chosen.yaml``).
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller.config import Config, ConfigError, config_from_dict, load_config
from controller.config.schema import to_plain
from controller.control.arm_model import ArmModel
from sim.experiments.executors import CLUSTER_HINT, Executor
from sim.experiments.hand_scenario import (
    CF_VST_K2,
    CFORCE_DAMPING,
    LEASH_RAD,
    POLICIES,
    TAPER_KS,
    HandScenario,
    hand_config,
)
from sim.experiments.suite import draw_scenario, suite_jobs, summarise
from sim.runners.vision_lockstep import build_index, experiment_config


@dataclass(frozen=True)
class Knob:
    """One searched parameter: a dotted config key, its range, and the policies it matters for."""

    key: str
    lo: float = 0.0
    hi: float = 1.0
    kind: str = "float"  # "float" | "int" | "bool"
    log: bool = False
    policies: tuple[str, ...] | None = None  # None: every policy
    doc: str = ""


#: The search space. To search a new safety setting, add its row (the key must be in the config schema and the
#: range inside the schema's limits: ``validate_space`` checks both, ``tests/test_tune.py`` runs it).
SPACE: tuple[Knob, ...] = (
    Knob("cforce.ks", 0.05, 2.0, log=True, doc="C-Force field gain K_S"),
    Knob("cforce.radius_rad", 0.2, 0.6, doc="C-Force radius: cells beyond it do not act"),
    Knob("cforce.taper", kind="bool", doc="tapered field (F_R rises from zero at the radius)"),
    Knob("control.cforce_damping", 0.0, 15.0, doc="damping along F_R, units of Kd (beta)"),
    Knob("control.cforce_leash_rad", 0.0, 0.3, doc="leash on the PD attractor"),
    Knob("stiffness.k2", 0.02, 2.0, log=True, policies=("CF-VST",), doc="CF-VST gain K2 (bar Nm)"),
    Knob("stiffness.k1", 0.2, 5.0, log=True, policies=("combined",), doc="combined policy gain K1 (bar rad/s)"),
    Knob("stiffness.gamma", 0.0, 2.0, policies=("combined",), doc="combined policy vision weight gamma"),
)

#: Today's hand-tuned values (docs/experiments.md, ``hand_config``): the first trial of every new study.
HAND_TUNED: dict[str, Any] = {
    "cforce.ks": TAPER_KS, "cforce.radius_rad": 0.35, "cforce.taper": True,
    "control.cforce_damping": CFORCE_DAMPING, "control.cforce_leash_rad": LEASH_RAD,
    "stiffness.k2": CF_VST_K2, "stiffness.k1": 1.0, "stiffness.gamma": 0.5,
}

#: (name, direction) of the objectives, in the order Optuna stores them
OBJECTIVES: tuple[tuple[str, str], ...] = (
    ("contact_share", "minimize"), ("within_iso_share", "maximize"),
    ("peak_force_n_mean", "minimize"), ("task_time_s_mean", "minimize"),
)
SECTIONS = ("cforce", "control", "stiffness")


class TuneError(RuntimeError):
    """A study that cannot be run or resumed as asked (settings differ, Optuna missing, bad knob)."""


def _field_meta(key: str) -> tuple[Any, dict[str, Any]]:
    import dataclasses

    section, _, name = key.partition(".")
    sec = {f.name: f for f in dataclasses.fields(Config)}.get(section)
    if sec is None or not name:
        raise TuneError(f"{key}: not a configuration key")
    cls = type(getattr(Config(), section))
    f = {f.name: f for f in dataclasses.fields(cls)}.get(name)
    if f is None:
        raise TuneError(f"{key}: not a configuration key")
    return f.type, dict(f.metadata)


def validate_space(space: Sequence[Knob]) -> None:
    """Every knob names a config key, lies inside the schema's limits and holds its hand-tuned value."""
    for k in space:
        _t, meta = _field_meta(k.key)
        if k.kind not in ("float", "int", "bool"):
            raise TuneError(f"{k.key}: kind must be float, int or bool")
        if k.kind != "bool":
            if not k.lo < k.hi or (k.log and k.lo <= 0):
                raise TuneError(f"{k.key}: range [{k.lo}, {k.hi}] is empty (or not > 0 on a log scale)")
            if (meta.get("lo") is not None and k.lo < meta["lo"]) or (meta.get("hi") is not None
                                                                       and k.hi > meta["hi"]):
                raise TuneError(f"{k.key}: range [{k.lo}, {k.hi}] leaves the schema's [{meta['lo']}, {meta['hi']}]")
        if k.policies is not None and not set(k.policies) <= set(POLICIES):
            raise TuneError(f"{k.key}: unknown policies {sorted(set(k.policies) - set(POLICIES))}")
        v = HAND_TUNED.get(k.key)
        if v is not None and k.kind != "bool" and not k.lo <= v <= k.hi:
            raise TuneError(f"{k.key}: hand-tuned value {v} is outside [{k.lo}, {k.hi}]")


def space_for(policies: Sequence[str], names: Sequence[str] | None = None,
              space: Sequence[Knob] = SPACE) -> list[Knob]:
    """The knobs that act under ``policies`` (all of them, or those named in ``names``)."""
    if names:
        known = {k.key for k in space}
        bad = [n for n in names if n not in known]
        if bad:
            raise TuneError(f"unknown knob(s) {', '.join(bad)}; searchable: {', '.join(sorted(known))}")
    out = [k for k in space if (not names or k.key in names)
           and (k.policies is None or set(k.policies) & set(policies))]
    if not out:
        raise TuneError("no knob acts under these policies; nothing to search")
    validate_space(out)
    return out


def objectives(rows: Sequence[Mapping[str, Any]], duration_s: float, t_move_s: float) -> dict[str, float]:
    """Safety vs time over a trial's runs. A run with no contact has peak force 0 (so fewer contacts also
    lower the mean); a run that never reaches its target counts the whole window after the move command
    (``duration_s - t_move_s``) as its task time, so giving up on the task is never the fast option."""
    if not rows:
        raise ValueError("no runs")
    window = duration_s - t_move_s
    times = [r["time_to_target_s"] if r["time_to_target_s"] is not None else window for r in rows]
    return {
        "contact_share": sum(bool(r["contact"]) for r in rows) / len(rows),
        "within_iso_share": sum(bool(r["within_iso"]) for r in rows) / len(rows),
        "peak_force_n_mean": float(np.mean([r["peak_force_n"] for r in rows])),
        "task_time_s_mean": float(np.mean(times)),
    }


@dataclass(frozen=True)
class TuneSetup:
    """What a trial runs: kept in the study, so every worker of a study evaluates trials the same way."""

    seeds: int = 8
    first_seed: int = 1000
    methods: tuple[str, ...] = ("md",)
    policies: tuple[str, ...] = ("CF-VST",)
    grid: int = 24
    duration_s: float = 5.0
    knobs: tuple[str, ...] = ()

    def plain(self) -> dict[str, Any]:
        return {"seeds": self.seeds, "first_seed": self.first_seed, "methods": list(self.methods),
                "policies": list(self.policies), "grid": self.grid, "duration_s": self.duration_s,
                "knobs": list(self.knobs)}


def _optuna() -> Any:
    try:
        import optuna
    except ImportError:
        raise TuneError(f"softarm tune needs Optuna: {CLUSTER_HINT}") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def default_storage(out_dir: Path) -> str:
    return f"sqlite:///{(out_dir / 'study.db').resolve()}"


def open_study(storage: str, name: str, setup: TuneSetup | None, *, sampler: str = "tpe", sampler_seed: int = 0,
               population: int = 16) -> Any:
    """Create or load the study. ``setup`` None: load only (``--report``), an error if it does not exist.
    Heartbeats mark the trial of a worker that died as failed and queue it again (RetryFailedTrialCallback)."""
    optuna = _optuna()
    with warnings.catch_warnings():  # heartbeats and multivariate TPE are marked experimental by Optuna
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        store = optuna.storages.RDBStorage(
            storage, heartbeat_interval=30, grace_period=120,
            heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=1))
        if sampler == "tpe":
            smp = optuna.samplers.TPESampler(seed=sampler_seed, n_startup_trials=min(8, max(2, population // 2)),
                                             multivariate=True)
        elif sampler == "nsga2":
            smp = optuna.samplers.NSGAIISampler(seed=sampler_seed, population_size=population)
        else:
            raise TuneError(f"sampler must be 'tpe' or 'nsga2', got {sampler!r}")
    if setup is None:
        try:
            return optuna.load_study(study_name=name, storage=store, sampler=smp)
        except KeyError:
            raise TuneError(f"no study {name!r} in {storage}") from None
    study = optuna.create_study(storage=store, study_name=name, sampler=smp, load_if_exists=True,
                                directions=[d for _n, d in OBJECTIVES])
    have = study.user_attrs.get("setup")
    if have is None:
        study.set_user_attr("setup", setup.plain())
        study.set_user_attr("objectives", [n for n, _d in OBJECTIVES])
        knobs = space_for(setup.policies, setup.knobs)
        study.enqueue_trial({k.key: HAND_TUNED[k.key] for k in knobs if k.key in HAND_TUNED},
                            user_attrs={"hand_tuned": True})
    elif have != setup.plain():
        diff = sorted(k for k in set(have) | set(setup.plain()) if have.get(k) != setup.plain().get(k))
        raise TuneError(f"study {name!r} in {storage} was made with other settings (differs in: {', '.join(diff)}: "
                        f"{', '.join(f'{k}={have.get(k)}' for k in diff)}); resume with those, or use another "
                        "--study name")
    return study


def setup_of(study: Any) -> TuneSetup:
    s = study.user_attrs["setup"]
    return TuneSetup(s["seeds"], s["first_seed"], tuple(s["methods"]), tuple(s["policies"]), s["grid"],
                     s["duration_s"], tuple(s["knobs"]))


class TrialFailed(RuntimeError):
    pass


def run_study(study: Any, executor: Executor, n_trials: int, *, cfg: Config | None = None,
              rows_path: Path | None = None, say: Any = print) -> int:
    """Run trials until the study holds ``n_trials`` complete ones (counting those of other workers and of
    earlier starts); returns how many this call completed."""
    optuna = _optuna()
    setup = setup_of(study)
    knobs = space_for(setup.policies, setup.knobs)
    base_cfg = experiment_config(cfg or load_config(), grid=setup.grid)
    arm = ArmModel.from_config(base_cfg.robot)
    base = HandScenario(t_move_s=0.4, duration_s=setup.duration_s)
    scenarios = [draw_scenario(s, arm, base) for s in range(setup.first_seed, setup.first_seed + setup.seeds)]
    build_index(base_cfg)
    complete = optuna.trial.TrialState.COMPLETE
    done_before = len(study.get_trials(deepcopy=False, states=(complete,)))
    remaining = n_trials - done_before
    if remaining <= 0:
        say(f"study {study.study_name!r} already has {done_before} complete trials (asked for {n_trials})")
        return 0
    t_start = time.monotonic()
    mine = [0]

    def objective(trial: Any) -> tuple[float, ...]:
        params: dict[str, Any] = {}
        for k in knobs:
            if k.kind == "bool":
                params[k.key] = trial.suggest_categorical(k.key, [False, True])
            elif k.kind == "int":
                params[k.key] = trial.suggest_int(k.key, int(k.lo), int(k.hi), log=k.log)
            else:
                params[k.key] = trial.suggest_float(k.key, k.lo, k.hi, log=k.log)
        t0 = time.monotonic()
        rows, failed = [], []
        for out in executor.run(base_cfg, suite_jobs(scenarios, setup.methods, setup.policies, params)):
            if out.ok and out.row is not None:
                rows.append(out.row)
            else:
                last = (out.error or "unknown error").strip().splitlines()[-1]
                failed.append(f"{out.job.key}: {last}")
        rows.sort(key=lambda r: (r["seed"], r["method"], r["policy"]))
        if rows_path is not None:
            with rows_path.open("a", encoding="utf-8") as f:
                for r in rows:
                    f.write(json.dumps({"trial": trial.number, **r}, sort_keys=True) + "\n")
        if failed:
            trial.set_user_attr("failed_runs", failed[:10])
            msg = f"trial {trial.number}: {len(failed)} of {len(failed) + len(rows)} run(s) failed, e.g. {failed[0]}"
            if not rows:  # nothing ran: a broken setup, not a bad point; stop instead of burning every trial
                raise TuneError(msg + "; stopping the study (every run of the trial failed)")
            raise TrialFailed(msg)
        obj = objectives(rows, setup.duration_s, base.t_move_s)
        trial.set_user_attr("summary", summarise(rows))
        trial.set_user_attr("wall_s", round(time.monotonic() - t0, 1))
        mine[0] += 1
        per = (time.monotonic() - t_start) / mine[0]
        left = max(0, remaining - mine[0])
        say(f"trial {trial.number}: " + ", ".join(f"{k} {v:.3g}" for k, v in obj.items())
            + f" ({time.monotonic() - t0:.0f} s; {done_before + mine[0]}/{n_trials} complete, ~{per * left / 60:.1f}"
              " min left)")
        return tuple(obj[n] for n, _d in OBJECTIVES)

    study.optimize(objective, n_trials=remaining, catch=(TrialFailed, ConfigError),
                   callbacks=[optuna.study.MaxTrialsCallback(n_trials, states=(complete,))])
    return mine[0]


def _values(t: Any) -> dict[str, float]:
    return {n: float(v) for (n, _d), v in zip(OBJECTIVES, t.values, strict=True)}


def front(study: Any) -> list[Any]:
    """The Pareto-optimal complete trials (Optuna's ``best_trials`` for a multi-objective study)."""
    return sorted(study.best_trials, key=lambda t: t.number)


def pick(trials: Sequence[Any], how: str = "knee") -> Any:
    """``knee``: on the front, the trial nearest the ideal point once each objective is scaled to [0, 1]
    over the front (each counted as a loss); a number: that trial."""
    if not trials:
        raise TuneError("the study has no complete trial yet")
    if how != "knee":
        try:
            n = int(how)
        except ValueError:
            raise TuneError(f"--pick must be 'knee' or a trial number, got {how!r}") from None
        for t in trials:
            if t.number == n:
                return t
        raise TuneError(f"trial {n} is not on the Pareto front ({', '.join(str(t.number) for t in trials)})")
    loss = np.array([[(-v if d == "maximize" else v) for (_n, d), v in zip(OBJECTIVES, t.values, strict=True)]
                     for t in trials])
    span = loss.max(axis=0) - loss.min(axis=0)
    scaled = (loss - loss.min(axis=0)) / np.where(span > 0, span, 1.0)
    return trials[int(np.argmin(np.linalg.norm(scaled, axis=1)))]


def snippet(params: Mapping[str, Any], setup: TuneSetup) -> dict[str, Any]:
    """The config sections that reproduce a trial's C-Force / stiffness setting (what ``hand_config`` sets plus
    the trial's knobs), as a YAML mapping ``check-config`` accepts; keys at their defaults are left out."""
    if len(setup.methods) != 1:
        raise TuneError("a config snippet needs a study over one C-Force method")
    from controller.config import with_keys

    cfg = with_keys(hand_config(Config(), setup.methods[0]), params)
    if len(setup.policies) == 1:
        pol, lo, hi = POLICIES[setup.policies[0]]
        cfg = with_keys(cfg, {"stiffness.policy": pol, "stiffness.min_pct": lo, "stiffness.max_pct": hi})
    default = Config()
    out: dict[str, Any] = {}
    for sec in SECTIONS:
        now, was = to_plain(getattr(cfg, sec)), to_plain(getattr(default, sec))
        diff = {k: v for k, v in now.items() if v != was[k]}
        if diff:
            out[sec] = diff
    config_from_dict(out)  # it must load on its own
    return out


#: set per run by the suite's --methods / --policies, so not taken from a parameter file
PER_RUN_KEYS = frozenset({"cforce.method", "stiffness.policy", "stiffness.min_pct", "stiffness.max_pct"})


def params_from_snippet(raw: Any, where: str = "parameters") -> dict[str, Any]:
    """A config snippet (``chosen.yaml``) as the dotted keys the suite sets over ``hand_config``; the keys
    the suite sets per run (method, policy and its range) are left to the suite."""
    if not isinstance(raw, dict):
        raise TuneError(f"{where}: must be a mapping of config sections")
    try:
        config_from_dict(raw)
    except ConfigError as exc:
        raise TuneError(f"{where}: {exc}") from None
    out: dict[str, Any] = {}
    for sec, body in raw.items():
        if not isinstance(body, dict):
            raise TuneError(f"{where}: {sec} must be a mapping")
        for k, v in body.items():
            if f"{sec}.{k}" not in PER_RUN_KEYS:
                out[f"{sec}.{k}"] = v
    return out


def write_report(study: Any, out_dir: Path, how: str = "knee") -> dict[str, Any]:
    """front.json, front.png and chosen.yaml from the study as it is now (also while other workers run)."""
    import yaml

    optuna = _optuna()
    setup = setup_of(study)
    done = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    best = front(study)
    chosen = pick(best, how)
    hand = next((t for t in done if t.user_attrs.get("hand_tuned")), None)
    out_dir.mkdir(parents=True, exist_ok=True)
    snip = snippet(chosen.params, setup)
    hand_line = ("\n# hand-tuned (trial " + str(hand.number) + "): "
                 + ", ".join(f"{k} {v:.4g}" for k, v in _values(hand).items())) if hand else ""
    head = (f"# softarm tune: study {study.study_name!r}, trial {chosen.number} of {len(done)} complete, picked "
            f"'{how}' on the Pareto front of {len(best)}\n# tuned on seeds {setup.first_seed}.."
            f"{setup.first_seed + setup.seeds - 1}, {'/'.join(setup.methods)} x {'/'.join(setup.policies)}, "
            f"grid {setup.grid}, {setup.duration_s:g} s scenarios\n# objectives: "
            + ", ".join(f"{k} {v:.4g}" for k, v in _values(chosen).items())
            + hand_line
            + "\n# validate: softarm check-config chosen.yaml; on other seeds: softarm experiment suite --params "
              f"chosen.yaml --methods {','.join(setup.methods)} --policies {','.join(setup.policies)} --out DIR\n")
    (out_dir / "chosen.yaml").write_text(head + yaml.safe_dump(snip, sort_keys=False), encoding="utf-8")
    doc = {"study": study.study_name, "setup": setup.plain(), "complete_trials": len(done),
           "objectives": [{"name": n, "direction": d} for n, d in OBJECTIVES],
           "front": [{"trial": t.number, "params": t.params, "objectives": _values(t),
                      "hand_tuned": bool(t.user_attrs.get("hand_tuned"))} for t in best],
           "hand_tuned": None if hand is None else {"trial": hand.number, "params": hand.params,
                                                    "objectives": _values(hand), "on_front": hand in best},
           "chosen": {"trial": chosen.number, "pick": how, "params": chosen.params, "objectives": _values(chosen)},
           "figures": ["front.png"]}
    (out_dir / "front.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    plot_front(done, best, chosen, hand, out_dir / "front.png", title=f"study {study.study_name!r}: "
               f"{len(done)} trials, {setup.seeds} seeds x {'/'.join(setup.methods)} x {'/'.join(setup.policies)}")
    return doc


def plot_front(done: Sequence[Any], best: Sequence[Any], chosen: Any, hand: Any, out: Path, title: str) -> None:
    """Each safety objective against task time: every trial, the Pareto front, the hand-tuned and chosen."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [("contact_share", "runs with contact (%)", 100.0),
             ("within_iso_share", "within ISO/TS 15066 (%)", 100.0),
             ("peak_force_n_mean", "mean peak force (N)", 1.0)]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.6))
    best_ids = {t.number for t in best}
    for ax, (key, label, scale) in zip(axes, names, strict=True):
        def xy(ts: Sequence[Any], key: str = key, scale: float = scale) -> tuple[list[float], list[float]]:
            return ([_values(t)["task_time_s_mean"] for t in ts], [scale * _values(t)[key] for t in ts])

        rest = [t for t in done if t.number not in best_ids]
        ax.scatter(*xy(rest), s=16, color="0.7", label=f"other trials ({len(rest)})")
        ax.scatter(*xy(best), s=30, color="tab:blue", label=f"Pareto front, 4 objectives ({len(best)})")
        if hand is not None:
            ax.scatter(*xy([hand]), s=160, marker="*", color="tab:orange", edgecolor="k", zorder=5,
                       label=f"hand-tuned (trial {hand.number})")
        ax.scatter(*xy([chosen]), s=150, facecolor="none", edgecolor="red", lw=1.8, zorder=6,
                   label=f"chosen (trial {chosen.number})")
        ax.set_xlabel("mean task time (s; unreached = whole window)")
        ax.set_ylabel(label)
        ax.grid(True, lw=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def describe(study: Any) -> list[str]:
    """One line per trial (state, objectives, params) for watching a study."""
    lines = []
    for t in study.get_trials(deepcopy=False):
        vals = "" if t.values is None else " ".join(f"{v:.3g}" for v in t.values)
        ps = ", ".join(f"{k.split('.')[-1]}={v:.3g}" if isinstance(v, float) else f"{k.split('.')[-1]}={v}"
                       for k, v in t.params.items())
        lines.append(f"#{t.number:<4d} {t.state.name:8s} {vals:32s} {ps}")
    return lines


__all__ = ["HAND_TUNED", "OBJECTIVES", "SPACE", "Knob", "TuneError", "TuneSetup", "describe", "front",
           "objectives", "open_study", "pick", "run_study", "snippet", "space_for", "validate_space",
           "write_report"]
