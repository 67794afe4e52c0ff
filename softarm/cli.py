"""The ``softarm`` command line; each subcommand lives in its own module in ``softarm.commands``.

Each command module provides ``add_arguments(parser)`` and ``run(args) -> int`` and is imported only when
run: heavy imports belong inside ``run`` so ``softarm --help`` stays instant and a robot PC without the
simulation extras can still run ``softarm controller``. What ``softarm --help`` says to a user is
:data:`ABOUT` and the command list grouped by :data:`SECTIONS`.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import signal
import sys
import threading
from collections.abc import Sequence

# command words -> (module, one-line help for a user)
COMMANDS: dict[str, tuple[str, str]] = {
    "check-config": ("softarm.commands.check_config",
                     "check a configuration file and show the CAN bus load it would cause"),
    "controller": ("softarm.commands.controller",
                   "run the controller service: reads the boards over CAN, avoids what the camera sees, "
                   "publishes telemetry"),
    "monitor": ("softarm.commands.monitor",
                "watch a running controller (or demo) live in the terminal, or as JSON lines"),
    "demo": ("softarm.commands.demo",
             "run the whole simulated system (arm, boards, camera, a hand walking in) and write a report "
             "with plots"),
    "camera": ("softarm.commands.camera", "run a depth camera driver (device, file or simulated scene)"),
    "calibrate camera": ("softarm.commands.calibrate_camera",
                         "estimate the depth camera's pose from the arm itself (self-calibration)"),
    "background learn": ("softarm.commands.background_learn",
                         "learn the static scene's background depth (the cell empty of people)"),
    "precompute": ("softarm.commands.precompute",
                   "build the arm's depth maps that obstacle mapping needs (cached; done on first use otherwise)"),
    "record": ("softarm.commands.record",
               "record a running controller's telemetry to an MCAP file (opens in Foxglove)"),
    "foxglove": ("softarm.commands.foxglove",
                 "live 3-D view of a running controller in Foxglove (a local WebSocket server)"),
    "sim plant": ("softarm.commands.sim_plant",
                  "simulated boards and arm on the configured CAN bus, standing in for the hardware"),
    "sim canhub": ("softarm.commands.sim_canhub",
                   "a CAN bus for processes on this computer, without root or CAN hardware"),
    "experiment fig7": ("softarm.commands.experiment_fig7", "paper Fig. 7: avoiding a static obstacle in 2-D C-space"),
    "experiment fig8": ("softarm.commands.experiment_fig8", "paper Fig. 8: avoiding a moving obstacle in 2-D C-space"),
    "experiment table1": ("softarm.commands.experiment_table1",
                          "paper Table I, Fig. 9-10: stiffness strategies in free motion and a clamped impact"),
    "experiment fig11": ("softarm.commands.experiment_fig11",
                         "paper Fig. 11: a sequence of targets around an obstacle in 3-D C-space"),
    "experiment hand": ("softarm.commands.experiment_hand",
                        "paper Fig. 12: a hand seen by the depth camera, held off and striking"),
    "experiment suite": ("softarm.commands.experiment_suite",
                         "many seeded hand approaches per avoidance method and stiffness policy"),
    "experiment strike": ("softarm.commands.experiment_strike",
                          "the fast hand strike at 1.2 and 2 m/s against its physical bound"),
    "experiment camera-sweep": ("softarm.commands.experiment_camera_sweep",
                                "hand contacts against the camera's rate and latency (where physics ends)"),
    "tune": ("softarm.commands.tune", "search safety parameters for the Pareto front of safety vs task time"),
    "bench loop": ("softarm.commands.bench_loop", "measure the control loop's timing at 500 Hz and 1 kHz"),
    "bench cobstacle": ("softarm.commands.bench_cobstacle", "measure how fast a depth frame becomes a C-obstacle"),
    "bench bodies": ("softarm.commands.bench_bodies",
                     "measure the static scene, body and track estimates against the simulation's truth"),
    "bench codec": ("softarm.commands.bench_codec", "measure the CAN encode/decode cost of one control cycle"),
}

#: what ``softarm --help`` says first, to someone who has never seen the project
ABOUT = """\
softarm controls a pneumatic, variable-stiffness 3-joint arm (the UNIPI SoftArm) so that it stays safe
next to a person: a depth camera's view becomes the set of arm poses that would collide, the arm is pushed
away from them, and its joints are made softer when it moves fast or comes close.

New here? `softarm demo --out demo-out` runs everything simulated in about 25 s and writes a report; while it
runs, `softarm monitor`, `softarm record --out run.mcap` or `softarm foxglove` in another terminal attach to
it by themselves. Every command takes --config FILE (default: the built-in settings, the same as
config/default.yaml) and -v for more logging; `softarm COMMAND --help` shows a command's options."""

#: command word (or first word) -> heading in ``softarm --help``; a command not listed goes under "other"
SECTIONS: dict[str, str] = {
    "demo": "try it", "controller": "on the robot", "camera": "on the robot", "check-config": "on the robot",
    "precompute": "on the robot", "calibrate": "on the robot", "background": "on the robot",
    "monitor": "watch a running system", "record": "watch a running system",
    "foxglove": "watch a running system", "sim": "simulated hardware", "experiment": "the paper's experiments",
    "bench": "measurements", "tune": "the paper's experiments",
}


def _groups() -> dict[str, dict[str, str]]:
    groups: dict[str, dict[str, str]] = {}
    for words, (_, helptext) in COMMANDS.items():
        head, _, tail = words.partition(" ")
        groups.setdefault(head, {})[tail] = helptext
    return groups


def top_help() -> str:
    """``softarm --help``: what the project is for, then every command under a heading, one line each."""
    import shutil
    import textwrap

    width = max(60, min(110, shutil.get_terminal_size((100, 24)).columns))
    words = list(COMMANDS)
    pad = max(len(w) for w in words) + 4
    order: dict[str, list[str]] = {}
    for w in words:
        order.setdefault(SECTIONS.get(w, SECTIONS.get(w.split(" ")[0], "other")), []).append(w)
    lines = ["usage: softarm COMMAND [options]     (softarm COMMAND --help: that command's options)", ""]
    lines += [textwrap.fill(p.replace("\n", " "), width) for p in ABOUT.split("\n\n") for p in (p, "")]
    for heading in [*dict.fromkeys(SECTIONS.values()), "other"]:
        if heading not in order:
            continue
        lines.append(f"{heading}:")
        for w in order[heading]:
            body = textwrap.wrap(COMMANDS[w][1], max(30, width - pad - 2))
            lines.append(f"  {w:{pad - 2}s}{body[0]}")
            lines += [" " * pad + b for b in body[1:]]
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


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
        if args_in and args_in[0] not in ("-h", "--help"):
            print("usage: softarm COMMAND [options]", file=sys.stderr)
            print(f"softarm: error: unknown command {args_in[0]!r}; choose from {', '.join(groups)} "
                  "(softarm --help says what each is for)", file=sys.stderr)
            return 2
        sys.stdout.write(top_help())
        return 0 if args_in else 2
    head = args_in[0]
    tails = groups[head]
    if "" in tails:
        words, rest = head, args_in[1:]
    else:
        if len(args_in) < 2 or args_in[1] not in tails:
            asked = len(args_in) > 1 and args_in[1] in ("-h", "--help")
            stream = sys.stdout if asked else sys.stderr
            print(f"usage: softarm {head} {{{','.join(tails)}}} [options]", file=stream)
            for t, h in tails.items():
                print(f"  {t:10s} {h}", file=stream)
            if not asked and len(args_in) > 1:
                print(f"softarm {head}: unknown {args_in[1]!r}", file=stream)
            return 0 if asked else 2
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
