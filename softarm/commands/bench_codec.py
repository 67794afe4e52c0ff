"""``softarm bench codec [--json [FILE]]``: CPU cost of one control cycle's CAN frames.

Per cycle the controller encodes SYNC + one VALVE_CMD per valve board and decodes one ENCODER_FB plus
one PRESSURE_FB per valve board. Measured three ways: the bare struct codecs (+ CRC), BoardLink's full
send/poll path on a null transport (Message objects, E2E checks, state update; no bus latency), and
cantools on the same frames for comparison (when installed).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", nargs="?", const="benchmarks/codec.json", default=None, metavar="FILE",
                        help="also write the figures as JSON (default FILE: benchmarks/codec.json)")
    parser.add_argument("--cycles", type=int, default=20000, help="cycles per repeat (default 20000)")
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions; the median is reported")


def _time_us(fn: Callable[[], None], cycles: int, repeats: int) -> dict[str, float]:
    per = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(cycles):
            fn()
        per.append((time.perf_counter() - t0) / cycles * 1e6)
    return {"median_us": round(statistics.median(per), 3), "min_us": round(min(per), 3)}


def run(args: argparse.Namespace) -> int:
    import can

    from controller.config import load_config
    from controller.service.boards_layout import layout_from_config
    from drivers.can import BoardLink
    from drivers.can.codec import EncoderFbCodec, PressureFbCodec, SyncCodec, ValveCmdCodec
    from drivers.can.e2e import crc_ok

    cfg = load_config(args.config)
    layout = layout_from_config(cfg)
    valves = [ValveCmdCodec(v.node_id) for v in layout.valve_by_joint]
    fbs = [PressureFbCodec(v.node_id) for v in layout.valve_by_joint]
    enc = EncoderFbCodec(layout.encoder_node_id)
    sync = SyncCodec()
    rx_frames = [(enc, enc.encode(1, 0, 0.1, -0.2, 0.3))] + [(f, f.encode(1, 0, 2.0, 1.0)) for f in fbs]
    p_ag, p_ant = [2.1, 1.9, 1.2], [1.0, 1.1, 1.3]

    def codec_encode() -> None:
        sync.encode(7)
        for j, c in enumerate(valves):
            c.encode(5, p_ag[j], p_ant[j])

    def codec_decode() -> None:
        for c, data in rx_frames:
            if crc_ok(c.seed, data):
                c.decode(data)

    class _NullBus(can.BusABC):
        """Transport stand-in: send drops, recv replays one cycle's feedback with rolling counters."""

        def __init__(self) -> None:
            super().__init__(channel="null")
            self.queue: list[can.Message] = []

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            pass

        def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
            return (self.queue.pop() if self.queue else None), False

    bus = _NullBus()
    link = BoardLink(bus, layout)
    rx_link = BoardLink(bus, layout)  # the poll side: its own SYNC counter, which the frames below echo
    n, r = args.cycles, args.repeats
    # one cycle's feedback frames per cycle, counters rolling, built before timing (the bus would build them)
    cycles_rx: list[list[can.Message]] = []
    for i in range(n * r + 1):
        c = i % 240 + 1  # the echo of the SYNC rx_link sends before the i-th poll
        frames = [can.Message(arbitration_id=enc.can_id, data=enc.encode(c, 0, 0.1, -0.2, 0.3),
                              is_extended_id=False)]
        frames += [can.Message(arbitration_id=f.can_id, data=f.encode(c, 0, 2.0, 1.0), is_extended_id=False)
                   for f in fbs]
        frames.reverse()
        cycles_rx.append(frames)
    it = iter(cycles_rx)
    now = [0.0]

    def link_send() -> None:
        link.send_setpoints(p_ag, p_ant)
        link.send_sync()

    def link_poll() -> None:
        bus.queue = next(it)
        now[0] += 0.002
        rx_link.send_sync(now[0])
        rx_link.poll(now[0])

    result: dict[str, Any] = {
        "what": f"CPU time per control cycle: encode SYNC + {len(valves)} VALVE_CMD, "
                f"decode ENCODER_FB + {len(fbs)} PRESSURE_FB",
        "command": "softarm bench codec --json",
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cycles": n,
        "repeats": r,
        "struct_encode_cycle": _time_us(codec_encode, n, r),
        "struct_decode_cycle": _time_us(codec_decode, n, r),
        "boardlink_send_cycle": _time_us(link_send, n, r),
        "boardlink_poll_cycle": _time_us(link_poll, n, r),
        "boardlink_note": "send: Message objects + CRC + counters, null transport; poll: the cycle's SYNC "
                          "(null transport) + python-can recv + length/CRC/SYNC-echo checks + state update for "
                          "one cycle's 4 frames",
    }
    if rx_link.counters["crc"] or rx_link.counters["counter_repeat"] or rx_link.counters["rx_ok"] != 4 * n * r:
        raise RuntimeError(f"benchmark frames were not all accepted: {rx_link.counters}")
    try:
        import cantools

        db: Any = cantools.database.load_file(str(Path(__file__).resolve().parents[2] / "config" / "softarm.dbc"))
        msgs = {m.frame_id: m for m in db.messages}
        tx_sigs = [(msgs[c.can_id], {"CRC": 0, "Counter": 5, "P_ag_set": p_ag[j], "P_ant_set": p_ant[j]})
                   for j, c in enumerate(valves)]
        sync_msg = msgs[sync.can_id]
        rx = [(msgs[c.can_id], bytes(d)) for c, d in rx_frames]

        def ct_encode() -> None:
            sync_msg.encode({"SYNC_Counter": 7})
            for m, s in tx_sigs:
                m.encode(s)

        def ct_decode() -> None:
            for m, d in rx:
                m.decode(d)

        m = max(1, n // 5)
        result["cantools_encode_cycle"] = _time_us(ct_encode, m, r)
        result["cantools_decode_cycle"] = _time_us(ct_decode, m, r)
        result["cantools_note"] = "without CRC computation; for comparison only, never used in the loop"
    except ImportError:
        result["cantools_note"] = "cantools not installed"
    bus.shutdown()
    for k, v in result.items():
        print(f"{k:24s} {v}")
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {out}")
    return 0
