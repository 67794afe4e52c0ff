"""``softarm`` command line: a registry of subcommands, each in its own module, imported only when run.

Each command module in ``softarm.commands`` provides ``add_arguments(parser)`` and ``run(args) -> int``.
Heavy imports belong inside ``run`` so ``softarm --help`` stays instant and a robot PC without the
simulation extras can still run ``softarm controller``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import signal
import sys
import threading
from collections.abc import Sequence

# command words -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "check-config": ("softarm.commands.check_config", "validate a configuration and show its CAN bus load"),
    "controller": ("softarm.commands.controller", "run the controller service in real time on the configured bus"),
    "monitor": ("softarm.commands.monitor", "show live telemetry from a running controller over Zenoh"),
    "demo": ("softarm.commands.demo", "run the whole simulated system and write a report with plots"),
    "camera": ("softarm.commands.camera", "run a depth camera driver publishing frames over Zenoh"),
    "calibrate camera": ("softarm.commands.calibrate_camera",
                         "estimate the depth camera's pose from the arm itself (self-calibration)"),
    "background learn": ("softarm.commands.background_learn",
                         "learn the static scene's background depth (the cell empty of people)"),
    "precompute": ("softarm.commands.precompute", "build the cached arm depth maps for C-obstacle mapping"),
    "record": ("softarm.commands.record", "record telemetry to an MCAP file"),
    "sim plant": ("softarm.commands.sim_plant", "run the simulated boards and plant on the configured bus"),
    "sim canhub": ("softarm.commands.sim_canhub", "a CAN bus for processes on this host: the udp_hub medium"),
    "experiment fig7": ("softarm.commands.experiment_fig7", "paper Fig. 7: static C-obstacle, 2-D C-space"),
    "experiment fig8": ("softarm.commands.experiment_fig8", "paper Fig. 8: moving C-obstacle, 2-D C-space"),
    "experiment table1": ("softarm.commands.experiment_table1", "paper Table I, Fig. 9-10: VST impact tests"),
    "experiment fig11": ("softarm.commands.experiment_fig11", "paper Fig. 11: 3-D C-space, injected C-obstacle"),
    "experiment hand": ("softarm.commands.experiment_hand", "paper Fig. 12: a simulated hand seen by the camera"),
    "experiment suite": ("softarm.commands.experiment_suite", "randomised hand-approach scenario suite"),
    "tune": ("softarm.commands.tune", "search safety parameters for the Pareto front of safety vs task time"),
    "bench loop": ("softarm.commands.bench_loop", "real-time loop lateness and compute time"),
    "bench cobstacle": ("softarm.commands.bench_cobstacle", "C-obstacle update latency"),
    "bench bodies": ("softarm.commands.bench_bodies", "static scene, bodies and tracks against the sim's truth"),
    "bench codec": ("softarm.commands.bench_codec", "CAN encode/decode cost per control cycle"),
}


def _groups() -> dict[str, dict[str, str]]:
    groups: dict[str, dict[str, str]] = {}
    for words, (_, helptext) in COMMANDS.items():
        head, _, tail = words.partition(" ")
        groups.setdefault(head, {})[tail] = helptext
    return groups


def _top_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="softarm", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for head, tails in _groups().items():
        if "" in tails:
            sub.add_parser(head, help=tails[""], add_help=False)
        else:
            sub.add_parser(head, help="; ".join(f"{t}: {h}" for t, h in tails.items()), add_help=False)
    return parser


def _command_parser(words: str, module_name: str, helptext: str) -> tuple[argparse.ArgumentParser, object]:
    parser = argparse.ArgumentParser(prog=f"softarm {words}", description=helptext)
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="configuration file (YAML); the embedded defaults when omitted")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    module = importlib.import_module(module_name)
    module.add_arguments(parser)
    return parser, module


def _interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    args_in = list(sys.argv[1:] if argv is None else argv)
    groups = _groups()
    if not args_in or args_in[0] in ("-h", "--help") or args_in[0] not in groups:
        parser = _top_parser()
        if args_in and args_in[0] not in ("-h", "--help"):
            parser.print_usage(sys.stderr)
            print(f"softarm: error: unknown command {args_in[0]!r}; choose from {', '.join(groups)}",
                  file=sys.stderr)
            return 2
        parser.print_help()
        return 0 if args_in else 2
    head = args_in[0]
    tails = groups[head]
    if "" in tails:
        words, rest = head, args_in[1:]
    else:
        if len(args_in) < 2 or args_in[1] not in tails:
            print(f"usage: softarm {head} {{{','.join(tails)}}} ...", file=sys.stderr)
            for t, h in tails.items():
                print(f"  {t:10s} {h}", file=sys.stderr)
            return 0 if len(args_in) > 1 and args_in[1] in ("-h", "--help") else 2
        words, rest = f"{head} {args_in[1]}", args_in[2:]
    module_name, helptext = COMMANDS[words]
    try:
        parser, module = _command_parser(words, module_name, helptext)
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.startswith("softarm.commands"):
            print(f"softarm: '{words}' is not available in this build", file=sys.stderr)
            return 2
        raise
    args = parser.parse_args(rest)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from controller.config import ConfigError

    # SIGTERM (systemd's stop, the demo's stop) is a Ctrl-C for every command: their KeyboardInterrupt and
    # finally paths close sessions and flush files. Commands with their own handler (controller, record,
    # sim plant, sim canhub) replace this one.
    if threading.current_thread() is threading.main_thread():  # tests call main() from threads too
        signal.signal(signal.SIGTERM, _interrupt)
    try:
        return int(module.run(args) or 0)  # type: ignore[attr-defined]
    except ConfigError as exc:
        print(f"softarm {words}: configuration error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"softarm {words}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
