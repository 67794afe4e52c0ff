"""``softarm experiment suite``: randomised hand approaches per C-Force method x stiffness policy, on a local
process pool or on Ray (``--executor ray``, the ``softarm[cluster]`` extra); resumable from ``--out``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path,
                        help="output directory (runs.jsonl as runs finish; results.json, summary.md, suite.png)")
    parser.add_argument("--seeds", type=int, default=20, help="number of scenarios (seeds first-seed..)")
    parser.add_argument("--first-seed", type=int, default=0, help="seed of the first scenario (default 0)")
    parser.add_argument("--methods", default="md,pd", help="comma-separated C-Force methods")
    parser.add_argument("--policies", default="MAX,CF-VST,combined", help="comma-separated stiffness policies")
    parser.add_argument("--grid", type=int, default=24, help="C-space cells per joint axis")
    parser.add_argument("--duration", type=float, default=5.0, help="length of each scenario (s, simulated)")
    parser.add_argument("--executor", choices=["local", "ray"], default="local",
                        help="local: spawn process pool; ray: each run a Ray task (pip install 'softarm[cluster]')")
    parser.add_argument("--address", default=None,
                        help="Ray cluster to join (auto, HOST:PORT, ray://HOST:10001); default: a local Ray "
                             "instance of --workers CPUs on loopback")
    parser.add_argument("--workers", type=int, default=2,
                        help="local: worker processes (1: in this process); local Ray: its CPUs")
    parser.add_argument("--camera-kill-before", type=float, default=None, metavar="S",
                        help="pair every run with one whose camera dies S s before the working run's closest "
                             "approach (the vision-lost fallback); the summary compares the pairs")
    parser.add_argument("--kill-camera", default=None, metavar="NAME",
                        help="with --camera-kill-before and a configuration of two or more cameras (--config): only "
                             "camera NAME dies in the twin; the map degrades to the other cameras")
    parser.add_argument("--params", type=Path, default=None,
                        help="YAML config snippet set over the hand experiments' C-Force/stiffness settings (e.g. "
                             "softarm tune's chosen.yaml); --config cannot: the suite sets those keys itself")
    parser.add_argument("--safety", default=None, metavar="VARIANTS",
                        help="comma-separated safety variants (paper, detect, ssm, all, evade, yield): the suite "
                             "once per variant into OUT/<variant>, compared by hand-speed bin in OUT/safety.md and "
                             "safety_bins.png")
    parser.add_argument("--fresh", action="store_true",
                        help="discard the runs already in --out instead of resuming from them")


def run(args: argparse.Namespace) -> int:
    from controller.config import load_config
    from sim.experiments.executors import make_executor
    from sim.experiments.run_store import StoreMismatch
    from sim.experiments.suite import run_suite

    if args.seeds < 1 or args.workers < 1 or args.duration <= 0.4:
        print("--seeds and --workers must be >= 1 and --duration > 0.4 s (the task move starts at 0.4 s)",
              file=sys.stderr)
        return 2
    cfg = load_config(args.config)
    from sim.experiments.suite import ignored_config_keys

    ignored = ignored_config_keys(cfg)
    if ignored:
        print(f"softarm experiment suite: warning: {args.config} sets {', '.join(ignored)}, which the hand "
              "experiments set for every run (hand_config); they are not used — pass such keys with --params FILE",
              file=sys.stderr)
    params = None
    if args.params is not None:
        import yaml

        from sim.experiments.tune import TuneError, params_from_snippet

        try:
            params = params_from_snippet(yaml.safe_load(args.params.read_text(encoding="utf-8")), str(args.params))
        except (OSError, yaml.YAMLError, TuneError) as exc:
            print(f"softarm experiment suite: --params: {exc}", file=sys.stderr)
            return 2
    try:
        executor = make_executor(args.executor, workers=args.workers, address=args.address)
    except (RuntimeError, ValueError) as exc:
        print(f"softarm experiment suite: {exc}", file=sys.stderr)
        return 2
    if args.safety:
        if args.camera_kill_before is not None or args.kill_camera is not None:
            executor.close()  # the per-variant suite has no camera-killed twins: refuse rather than drop them
            print("softarm experiment suite: --safety runs no camera-killed twins; for --camera-kill-before / "
                  "--kill-camera set the safety switches with --params FILE (safety: {contact_detection: true, "
                  "yield_to_bodies: true, ...}), one suite per set", file=sys.stderr)
            return 2
        return _run_safety(args, cfg, executor, params)
    try:
        res = run_suite(args.out, args.seeds, cfg, first_seed=args.first_seed, methods=args.methods.split(","),
                        policies=args.policies.split(","), grid=args.grid, executor=executor,
                        duration_s=args.duration, params=params, fresh=args.fresh, progress_out=sys.stderr,
                        camera_kill_before_s=args.camera_kill_before, kill_camera=args.kill_camera)
    except (StoreMismatch, ValueError) as exc:
        print(f"softarm experiment suite: {exc}", file=sys.stderr)
        return 2
    finally:
        executor.close()
    print((args.out / "summary.md").read_text(encoding="utf-8"))
    print(f"wrote {args.out / 'results.json'}: {len(res['runs'])} runs ({res['resumed_runs']} from an earlier "
          f"start), {res['wall_s']} s on {res['executor']} x{res['slots']}")
    if res["failed"]:
        print(f"{len(res['failed'])} run(s) failed: see {args.out / 'failures.jsonl'}; run the same command again "
              "to retry them", file=sys.stderr)
        return 1
    return 0


def _run_safety(args: argparse.Namespace, cfg: Any, executor: Any, params: Any) -> int:
    """--safety: one suite per variant and their comparison (sim.experiments.safety_suite)."""
    from sim.experiments.run_store import StoreMismatch
    from sim.experiments.safety_suite import run_safety_suite

    variants = [v.strip() for v in args.safety.split(",") if v.strip()]
    try:
        doc = run_safety_suite(args.out, args.seeds, variants, params=params, cfg=cfg,
                               first_seed=args.first_seed, methods=args.methods.split(","),
                               policies=args.policies.split(","), grid=args.grid, executor=executor,
                               duration_s=args.duration, fresh=args.fresh, progress_out=sys.stderr)
    except (StoreMismatch, ValueError) as exc:
        print(f"softarm experiment suite: {exc}", file=sys.stderr)
        return 2
    finally:
        executor.close()
    print((args.out / "safety.md").read_text(encoding="utf-8"))
    print(f"wrote {args.out / 'safety.json'} and {args.out / 'safety_bins.png'} ({', '.join(doc['variants'])})")
    return 0
