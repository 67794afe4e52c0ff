"""``softarm tune``: search the safety parameters (C-Force field, damping, leash, stiffness policy gains) for
the Pareto front of safety against task time on the suite's hand approaches (Optuna; ``softarm[cluster]``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path,
                        help="output directory: study.db (default store), front.png, front.json, chosen.yaml, "
                             "trial_rows.jsonl")
    parser.add_argument("--storage", default=None,
                        help="Optuna storage URL (default sqlite:///OUT/study.db); e.g. "
                             "postgresql://user@host/db for workers on many machines")
    parser.add_argument("--study", default="safety", help="study name inside the storage")
    parser.add_argument("--trials", type=int, default=20,
                        help="run until the study holds this many complete trials (all workers together)")
    parser.add_argument("--seeds", type=int, default=8, help="hand approaches per trial")
    parser.add_argument("--first-seed", type=int, default=1000,
                        help="first tuning seed (apart from the suite's 0.. so a choice can be checked on others)")
    parser.add_argument("--methods", default="md", help="comma-separated C-Force methods per trial")
    parser.add_argument("--policies", default="CF-VST", help="comma-separated stiffness policies per trial")
    parser.add_argument("--knobs", default="", help="comma-separated subset of the search space (default: all "
                                                    "that act under --policies); --list-knobs shows them")
    parser.add_argument("--list-knobs", action="store_true", help="print the search space and exit")
    parser.add_argument("--grid", type=int, default=24, help="C-space cells per joint axis")
    parser.add_argument("--duration", type=float, default=5.0, help="length of each scenario (s, simulated)")
    parser.add_argument("--sampler", choices=["tpe", "nsga2"], default="tpe",
                        help="multi-objective TPE (good for short studies) or NSGA-II (by generations)")
    parser.add_argument("--population", type=int, default=16, help="NSGA-II generation size; TPE: 2x its "
                                                                   "random start (at most 16)")
    parser.add_argument("--sampler-seed", type=int, default=0, help="seed of the search's sampler (default 0)")
    parser.add_argument("--executor", choices=["local", "ray"], default="local",
                        help="run the trials in local worker processes or as Ray tasks (default local)")
    parser.add_argument("--address", default=None, help="Ray cluster to join (default: local Ray on loopback)")
    parser.add_argument("--workers", type=int, default=2, help="local worker processes / local Ray CPUs")
    parser.add_argument("--pick", default="knee", help="the point written to chosen.yaml: 'knee' (nearest the "
                                                       "ideal on the front) or a trial number")
    parser.add_argument("--report", action="store_true",
                        help="run nothing: list the trials and write front.png / front.json / chosen.yaml from the "
                             "study as it is (watch a running study)")


def run(args: argparse.Namespace) -> int:
    from controller.config import load_config
    from sim.experiments.executors import make_executor
    from sim.experiments.tune import (
        SPACE,
        TuneError,
        TuneSetup,
        default_storage,
        describe,
        open_study,
        run_study,
        write_report,
    )

    if args.list_knobs:
        for k in SPACE:
            rng = "False/True" if k.kind == "bool" else f"[{k.lo:g}, {k.hi:g}]{' log' if k.log else ''}"
            print(f"{k.key:28s} {rng:20s} {'/'.join(k.policies) if k.policies else 'all policies':14s} {k.doc}")
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    storage = args.storage or default_storage(args.out)
    try:
        if args.report:
            study = open_study(storage, args.study, None)
        else:
            if args.seeds < 1 or args.trials < 1 or args.duration <= 0.4:
                raise TuneError("--seeds and --trials must be >= 1 and --duration > 0.4 s")
            setup = TuneSetup(args.seeds, args.first_seed, tuple(args.methods.split(",")),
                              tuple(args.policies.split(",")), args.grid, args.duration,
                              tuple(k for k in args.knobs.split(",") if k))
            study = open_study(storage, args.study, setup, sampler=args.sampler, sampler_seed=args.sampler_seed,
                               population=args.population)
            executor = make_executor(args.executor, workers=args.workers, address=args.address)
            try:
                print(f"study {args.study!r} in {storage}; watch it with: softarm tune --out {args.out} "
                      f"--report{'' if args.storage is None else ' --storage URL'}", flush=True)
                run_study(study, executor, args.trials, cfg=load_config(args.config),
                          rows_path=args.out / "trial_rows.jsonl", say=lambda m: print(m, flush=True))
            finally:
                executor.close()
        for line in describe(study):
            print(line)
        doc = write_report(study, args.out, args.pick)
    except (TuneError, RuntimeError, ValueError) as exc:
        print(f"softarm tune: {exc}", file=sys.stderr)
        return 2
    c = doc["chosen"]
    print(f"Pareto front: trials {', '.join(str(t['trial']) for t in doc['front'])}; chosen trial {c['trial']}: "
          + ", ".join(f"{k} {v:.3g}" for k, v in c["objectives"].items()))
    if doc["hand_tuned"]:
        h = doc["hand_tuned"]
        print(f"hand-tuned (trial {h['trial']}, {'on' if h['on_front'] else 'not on'} the front): "
              + ", ".join(f"{k} {v:.3g}" for k, v in h["objectives"].items()))
    print(f"wrote {args.out / 'front.png'}, {args.out / 'front.json'}, {args.out / 'chosen.yaml'}")
    return 0
