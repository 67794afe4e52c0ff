"""Bounded, seeded fuzzing of the controller's inputs: CAN frames on the bus, random bytes on Zenoh keys.

:func:`random_frames` mixes frame classes so every drop reason of ``BoardLink`` is exercised: random
standard ids and lengths (``unexpected_id``), the boards' own feedback/heartbeat/EMCY ids with the right
length and a random payload (``crc`` — about 1 in 256 passes the CRC-8 by chance, as does a heartbeat's
protocol-version byte, counted in :attr:`FuzzStats.crc_valid`, and may then be *accepted*), those ids
with a wrong length (``wrong_length``), extended and remote frames (``unexpected_id``) and optionally
error frames. The controller's own transmit ids (NMT, SYNC, VALVE_CMD) are skipped by default: a second
transmitter on them is a rogue-node fault the controller cannot see, not an input it parses.

``python -m sim.faults.fuzz can --config C --count N --rate HZ --seed S`` puts frames on the configured bus (inside
the test's network namespace for udp_multicast); ``python -m sim.faults.fuzz zenoh --connect EP --count N`` puts
random bytes on the command and depth keys. Each prints one JSON line of :class:`FuzzStats`.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Any

import can

from drivers.can import protocol as p
from drivers.can.e2e import crc_ok, id_seed
from drivers.can.layout import BoardLayout

FRAME_CLASSES = ("random_id", "board_id_random_payload", "board_id_wrong_length", "extended_or_remote",
                 "error_frame")


@dataclass
class FuzzStats:
    sent: int = 0
    by_class: Counter[str] = field(default_factory=Counter)
    crc_valid: int = 0  # board-id frames of the right length whose random payload passes the CRC by chance
    wall_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["by_class"] = dict(self.by_class)
        return d


def controller_tx_ids(layout: BoardLayout) -> set[int]:
    return {p.NMT_ID, p.SYNC_ID} | {p.VALVE_CMD_BASE + v.node_id for v in layout.valve}


def board_rx_ids(layout: BoardLayout) -> dict[int, int]:
    """The ids the controller parses → their DLC."""
    out = {p.PRESSURE_FB_BASE + v.node_id: p.PRESSURE_FB_DLC for v in layout.valve}
    out[p.ENCODER_FB_BASE + layout.encoder_node_id] = p.ENCODER_FB_DLC
    for n in layout.node_ids:
        out[p.HEARTBEAT_BASE + n] = p.HEARTBEAT_DLC
        out[p.EMCY_BASE + n] = p.EMCY_DLC
    return out


def passes_e2e(cid: int, data: bytes | bytearray) -> bool:
    """A board frame the link's first check lets through: CRC-8H2F ok, or (heartbeats carry no CRC) the
    protocol version byte right."""
    if p.HEARTBEAT_BASE < cid <= p.HEARTBEAT_BASE + 127:
        return len(data) == p.HEARTBEAT_DLC and data[3] == p.PROTOCOL_VERSION
    pos = 7 if p.EMCY_BASE < cid <= p.EMCY_BASE + 127 else 0
    return crc_ok(id_seed(cid, len(data)), data, pos)


def random_frames(rng: random.Random, layout: BoardLayout, n: int, *, error_frames: bool = False,
                  include_controller_ids: bool = False, stats: FuzzStats | None = None) -> list[can.Message]:
    skip = set() if include_controller_ids else controller_tx_ids(layout)
    rx = board_rx_ids(layout)
    rx_ids = sorted(rx)
    classes = list(FRAME_CLASSES if error_frames else FRAME_CLASSES[:-1])
    out: list[can.Message] = []
    while len(out) < n:
        kind = rng.choice(classes)
        if kind == "random_id":
            cid = rng.randrange(0x800)
            if cid in skip:
                continue
            data = rng.randbytes(rng.randrange(9))
            if cid in rx and len(data) == rx[cid] and stats is not None and passes_e2e(cid, data):
                stats.crc_valid += 1
            m = can.Message(arbitration_id=cid, data=data, is_extended_id=False)
        elif kind == "board_id_random_payload":
            cid = rng.choice(rx_ids)
            data = rng.randbytes(rx[cid])
            if stats is not None and passes_e2e(cid, data):
                stats.crc_valid += 1
            m = can.Message(arbitration_id=cid, data=data, is_extended_id=False)
        elif kind == "board_id_wrong_length":
            cid = rng.choice(rx_ids)
            dlc = rng.choice([d for d in range(9) if d != rx[cid]])
            m = can.Message(arbitration_id=cid, data=rng.randbytes(dlc), is_extended_id=False)
        elif kind == "extended_or_remote":
            if rng.random() < 0.5:
                m = can.Message(arbitration_id=rng.randrange(1 << 29), data=rng.randbytes(rng.randrange(9)),
                                is_extended_id=True)
            else:
                m = can.Message(arbitration_id=rng.choice(rx_ids), is_remote_frame=True, dlc=rng.randrange(9),
                                is_extended_id=False)
        else:
            m = can.Message(arbitration_id=rng.randrange(0x200), data=rng.randbytes(8), is_error_frame=True,
                            is_extended_id=False)
        if stats is not None:
            stats.by_class[kind] += 1
        out.append(m)
    return out


def random_payloads(rng: random.Random, n: int, max_len: int = 512) -> list[bytes]:
    """Random bytes, plus a share of near-JSON (truncated objects, wrong types) to get past the first parse."""
    junk = [b'{"q": [', b'{"q": "x"}', b'{"q": [1e999, 0, 0]}', b'[1, 2]', b'{"policy": 7}', b'null', b'{"id": {}}',
            b'\xff\xfe', b'{"q": [0, 0, 0], "zzz": 1}', b'SADF\x01\x00']
    out = []
    for _ in range(n):
        r = rng.random()
        if r < 0.2:
            out.append(rng.choice(junk) + rng.randbytes(rng.randrange(8)))
        else:
            out.append(rng.randbytes(rng.randrange(1, max_len)))
    return out


def fuzz_can(cfg_path: str | None, count: int, rate_hz: float, seed: int, error_frames: bool) -> FuzzStats:
    from controller.config import load_config
    from controller.service.boards_layout import layout_from_config
    from drivers.can import open_bus

    cfg = load_config(cfg_path)
    stats = FuzzStats()
    frames = random_frames(random.Random(seed), layout_from_config(cfg), count, error_frames=error_frames,
                           stats=stats)
    bus = open_bus(cfg.bus.interface, cfg.bus.channel, cfg.bus.bitrate)
    t0 = time.monotonic()
    try:
        for i, m in enumerate(frames):
            due = t0 + i / rate_hz
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            try:
                bus.send(m)
                stats.sent += 1
            except (can.CanError, OSError):
                pass
    finally:
        stats.wall_s = round(time.monotonic() - t0, 3)
        bus.shutdown()
    return stats


def fuzz_zenoh(connect: list[str], robot: str, count: int, rate_hz: float, seed: int, keys: list[str]) -> FuzzStats:
    from drivers.zenoh_session import open_session

    rng = random.Random(seed)
    stats = FuzzStats()
    session = open_session(connect=connect)
    root = f"softarm/{robot}"
    t0 = time.monotonic()
    try:
        for i, payload in enumerate(random_payloads(rng, count)):
            key = rng.choice(keys)
            delay = t0 + i / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            session.put(f"{root}/{key}", payload)
            stats.sent += 1
            stats.by_class[key] += 1
        time.sleep(0.2)  # let the last puts leave before the session closes
    finally:
        stats.wall_s = round(time.monotonic() - t0, 3)
        session.close()
    return stats


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.faults.fuzz")
    sub = ap.add_subparsers(dest="what", required=True)
    c = sub.add_parser("can")
    c.add_argument("--config", default=None)
    c.add_argument("--error-frames", action="store_true")
    z = sub.add_parser("zenoh")
    z.add_argument("--connect", action="append", required=True)
    z.add_argument("--robot", default="arm1")
    z.add_argument("--keys", default="cmd/move,cmd/stiffness,cmd/stop,cmd/reset,cmd/bogus,camera/cam0/depth")
    for s in (c, z):
        s.add_argument("--count", type=int, default=2000)
        s.add_argument("--rate", type=float, default=1000.0, help="items per second")
        s.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    if a.what == "can":
        st = fuzz_can(a.config, a.count, a.rate, a.seed, a.error_frames)
    else:
        st = fuzz_zenoh(a.connect, a.robot, a.count, a.rate, a.seed, a.keys.split(","))
    print(json.dumps(st.as_dict()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
