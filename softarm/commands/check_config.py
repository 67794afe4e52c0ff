"""``softarm check-config [FILE]``: validate a configuration, summarise it, and refuse one whose worst-case
CAN bus load exceeds its budget (or whose timing cannot work) with the figure and what to change."""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from controller.config import Config

BITRATES = (125_000, 250_000, 500_000, 1_000_000)  # BusConfig.bitrate choices
DBC_NODES = (1, 2, 3, 10)  # the node ids config/softarm.dbc lists
SYNC_COUNTER_VALUES = 240  # the SYNC counter / feedback echo runs 1..240 (drivers/can/protocol.py)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", nargs="?", metavar="FILE", help="configuration file (same as --config FILE)")


def _fmt_rate(bits: float) -> str:
    return f"{bits / 1000:.1f} kbit/s"


def bus_problems(cfg: Config, rate_hz: float | None = None) -> list[str]:
    """Why the bus cannot carry the cyclic traffic at ``rate_hz`` (default ``loop.rate_hz``), each with its
    fixes; empty when it can: the worst cycle must fit one period and the average load ``bus.load_budget``
    (docs/can-protocol.md "Bus load")."""
    from dataclasses import replace

    from controller.service.boards_layout import layout_from_config
    from drivers.can.busload import bus_load, cycle_schedule, max_rate_hz

    layout = layout_from_config(cfg)
    rate, bus = rate_hz or cfg.loop.rate_hz, cfg.bus
    fdr = bus.fd_data_bitrate if bus.fd else None
    load = bus_load(layout, rate, bus.bitrate, fdr)
    sched = cycle_schedule(layout, rate, bus.bitrate, fdr)
    problems: list[str] = []
    if not sched.fits:
        problems.append(f"the worst control cycle carries {sched.worst_bits:.0f} bit, one {1000 / rate:.3g} ms period "
                        f"holds {sched.capacity_bits:.0f} at {bus.bitrate} bit/s: frames of one cycle would spill "
                        f"into the next; lower loop.rate_hz, raise feedback_divider or bus.bitrate")
    if load.load > bus.load_budget:
        top = max_rate_hz(layout, bus.bitrate, bus.load_budget, fdr)
        fixes = [f"lower loop.rate_hz to <= {math.floor(top)} Hz"]
        for d in range(2, 101):
            dl = replace(layout, valve=tuple(replace(v, feedback_divider=max(d, v.feedback_divider))
                                             for v in layout.valve))
            trial = bus_load(dl, rate, bus.bitrate, fdr)
            if trial.load <= bus.load_budget:
                fixes.append(f"raise boards.valve[*].feedback_divider to {d} ({trial.load:.1%})")
                break
        for br in BITRATES:
            if br > bus.bitrate and bus_load(layout, rate, br, fdr).load <= bus.load_budget:
                fixes.append(f"raise bus.bitrate to {br} ({bus_load(layout, rate, br, fdr).load:.1%})")
                break
        problems.append(f"worst-case CAN bus load {load.load:.1%} ({load.bits_per_s:.0f} bit/s of "
                        f"{bus.bitrate} bit/s) at {rate:g} Hz exceeds bus.load_budget {bus.load_budget:.0%}; "
                        + "; or ".join(fixes))
    return problems


def report(cfg: Config) -> tuple[list[str], list[str]]:
    """Summary lines and problems (a non-empty problem list means the configuration is refused)."""

    from controller.service.boards_layout import layout_from_config
    from drivers.can.busload import bus_load, cycle_schedule, max_rate_hz

    layout = layout_from_config(cfg)
    rate, bus, b = cfg.loop.rate_hz, cfg.bus, cfg.boards
    fdr = bus.fd_data_bitrate if bus.fd else None  # CAN FD: the cyclic frames' data phase at this rate
    load = bus_load(layout, rate, bus.bitrate, fdr)
    r = cfg.robot
    lines = [
        f"robot: {len(r.links)} links, L = {' / '.join(f'{lk.length_m:.2f}' for lk in r.links)} m, "
        f"m = {' / '.join(f'{lk.mass_kg:g}' for lk in r.links)} kg, joint limits "
        f"{' / '.join(f'±{x:g}' for x in r.joint_limit_rad)} rad",
        f"pressure: <= {cfg.pressure.p_max_bar:g} bar per muscle, P_t max {cfg.pressure.pt_max_bar:g} bar",
        "boards:",
    ]
    for v in layout.valve_by_joint:
        lines.append(f"  valve/pressure node {v.node_id:3d} -> joint {v.joint}: safe {v.safe_pressure_bar[0]:g} / "
                     f"{v.safe_pressure_bar[1]:g} bar, pressure feedback every {v.feedback_divider} SYNC "
                     f"({rate / v.feedback_divider:g} Hz)")
    lines.append(f"  encoder node {layout.encoder_node_id:3d}: q1..q3 on every SYNC ({rate:g} Hz)")
    lines.append(f"timing: loop {rate:g} Hz ({1000 / rate:.3g} ms), heartbeat {b.heartbeat_period_ms:g} ms "
                 f"(lost after {b.heartbeat_timeout_ms:g} ms), board watchdog {b.watchdog_timeout_ms:g} ms, "
                 f"feedback stale after {b.feedback_timeout_ms:g} ms")
    lines.append(f"bus: {bus.interface} '{bus.channel}' at {bus.bitrate // 1000} kbit/s, "
                 f"load budget {bus.load_budget:.0%}")
    kind = (f"CAN FD frames with bit-rate switch to {bus.fd_data_bitrate // 1_000_000} Mbit/s, in nominal bit "
            "times" if bus.fd else "classic frames")
    lines.append(f"CAN bus load at {rate:g} Hz (worst-case bit stuffing, {kind}, 11-bit ids):")
    for it in load.items:
        lines.append(f"  {it.name:12s} {it.frames_per_s:8.1f} frames/s x {it.bits_per_frame:3.0f} bit = "
                     f"{it.bits_per_s:9.0f} bit/s  {it.bits_per_s / bus.bitrate:6.2%}")
    top = max_rate_hz(layout, bus.bitrate, bus.load_budget, fdr)
    lines.append(f"  {'total':12s} {load.bits_per_s:35.0f} bit/s  {load.load:6.2%} of {_fmt_rate(bus.bitrate)} "
                 f"(budget {bus.load_budget:.0%}; highest loop rate within it: {math.floor(top)} Hz)")

    sched = cycle_schedule(layout, rate, bus.bitrate, fdr)
    lines.append(f"  worst cycle: {sched.worst_bits:.0f} of {sched.capacity_bits:.0f} bit per {1000 / rate:.3g} ms "
                 f"({sched.worst_bits / sched.capacity_bits:.1%}; heartbeats staggered over their period, "
                 f"pressure dividers phased by joint); every heartbeat in one cycle: "
                 f"{sched.worst_coincident_bits:.0f} bit ({sched.worst_coincident_bits / sched.capacity_bits:.1%})")
    if sched.fits and sched.worst_coincident_bits > sched.capacity_bits:
        lines.append("  note: heartbeats of drifting board clocks that meet in one cycle would not fit it; they "
                     "have the lowest priority, so only they wait (a cycle, within their timeout)")
    if not bus.fd:
        fd_rate = bus.fd_data_bitrate
        fd = bus_load(layout, rate, bus.bitrate, fd_rate)
        fd_sched = cycle_schedule(layout, rate, bus.bitrate, fd_rate)
        lines.append(f"  as CAN FD (bus.fd, data phase {fd_rate // 1_000_000} Mbit/s, bit-rate switch): {fd.load:.1%} "
                     f"average, worst cycle {fd_sched.worst_bits:.0f} bit "
                     f"({fd_sched.worst_bits / fd_sched.capacity_bits:.1%})")
    wrap_ms = 1000.0 * SYNC_COUNTER_VALUES / rate
    if b.watchdog_timeout_ms >= wrap_ms or b.feedback_timeout_ms >= wrap_ms:
        lines.append(f"note: the E2E sequence counters wrap every {wrap_ms:.4g} ms at {rate:g} Hz, within "
                     f"boards.watchdog_timeout_ms / feedback_timeout_ms: a run of lost frames that long is "
                     f"miscounted (still caught by the timeouts)")

    problems: list[str] = bus_problems(cfg)
    for v in layout.valve_by_joint:
        period_ms = 1000.0 * v.feedback_divider / rate
        if period_ms >= b.feedback_timeout_ms:
            problems.append(f"boards.valve (node {v.node_id}): pressure feedback every {period_ms:g} ms is never "
                            f"fresher than boards.feedback_timeout_ms = {b.feedback_timeout_ms:g}; lower "
                            f"feedback_divider or raise feedback_timeout_ms")
        for side, pv in zip(("agonist", "antagonist"), v.safe_pressure_bar, strict=True):
            if pv > cfg.pressure.p_max_bar:
                problems.append(f"boards.valve (node {v.node_id}): safe {side} pressure {pv:g} bar exceeds "
                                f"pressure.p_max_bar = {cfg.pressure.p_max_bar:g}")
        total = sum(v.safe_pressure_bar)
        if total > cfg.pressure.pt_max_bar:
            problems.append(f"boards.valve (node {v.node_id}): safe pressures {v.safe_pressure_bar[0]:g} + "
                            f"{v.safe_pressure_bar[1]:g} = {total:g} bar exceed pressure.pt_max_bar = "
                            f"{cfg.pressure.pt_max_bar:g} (P_t at 100 % stiffness)")
    from controller.service.auth import inspect_zenoh_file, real_bus

    zf = cfg.zenoh.config_file
    sec = inspect_zenoh_file(zf) if zf else None
    if sec is not None and "does not exist" in sec.problem:
        problems.append(f"zenoh.config_file = {zf!r}: no such file")
    elif sec is not None and sec.problem:
        lines.append(f"note: {sec.problem}: right for a peer (camera, monitor), refused by `softarm controller` "
                     "(docs/security.md)")
    elif sec is not None:
        lines.append(f"zenoh: peers authenticated ({sec.authenticated}), access control on")
    elif not cfg.zenoh.allow_unauthenticated:
        lines.append("note: zenoh.config_file is empty: `softarm controller` refuses to open Zenoh without "
                     "authenticated peers (docs/security.md); a peer (camera, monitor) connects without credentials")
    if cfg.zenoh.allow_unauthenticated:
        if real_bus(cfg):
            problems.append(f"zenoh.allow_unauthenticated on a real CAN bus ({bus.interface} '{bus.channel}'): "
                            "the controller refuses it")
        else:
            lines.append("WARNING: zenoh.allow_unauthenticated is set: any peer that reaches the controller's "
                         "endpoints may command the arm and inject depth frames (development only)")
    if b.watchdog_timeout_ms < 3 * 1000.0 / rate:
        problems.append(f"boards.watchdog_timeout_ms = {b.watchdog_timeout_ms:g} is under 3 loop periods "
                        f"({3000.0 / rate:.3g} ms): one late cycle would trip every board")
    if layout.node_ids != DBC_NODES:
        lines.append(f"note: node ids {layout.node_ids} differ from config/softarm.dbc's {DBC_NODES}: "
                     "tools decoding with that DBC will not name these frames")
    return lines, problems


def run(args: argparse.Namespace) -> int:
    """Never a traceback: a configuration problem is one bounded line; so is an unexpected error."""
    from controller.config import ConfigError, load_config
    from controller.config.schema import MAX_MESSAGE_CHARS, bounded

    path = args.file or args.config
    try:
        cfg = load_config(path)
        lines, problems = report(cfg)
    except ConfigError:
        raise  # the CLI prints it as one line
    except Exception as exc:  # noqa: BLE001 - whatever a file holds, the operator gets a line, not a traceback
        print(bounded(f"softarm check-config: {path}: cannot check this configuration "
                      f"({type(exc).__name__}: {exc})", MAX_MESSAGE_CHARS))
        return 2
    print(f"configuration: {path or 'embedded defaults'}")
    for line in lines:
        print(line)
    from controller.safety.config_check import safety_notes, safety_warnings

    for w in safety_warnings(cfg):
        print(f"WARNING: {w}")
    for n in safety_notes(cfg):
        print(f"note: {n}")
    if problems:
        for prob in problems:
            print(f"REFUSED: {prob}")
        return 2
    print("OK")
    return 0
