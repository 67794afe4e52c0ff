"""In-process fuzz of every decoder the service feeds untrusted bytes to: BoardLink.poll (CAN), the depth
wire decoder and the command validator. Deterministic seeds, a few thousand inputs each, well under a second.

Properties: nothing raises; every received frame is accounted for exactly once (accepted or dropped by one
reason); a single flipped bit in a valid frame is always caught (CRC-8 and CRC-32 detect every single-bit
error); whatever is accepted is within the protocol's ranges / the command limits.
"""

from __future__ import annotations

import json
import math
import random
from typing import Any

import can
import numpy as np
import pytest

from controller.config import load_config
from controller.service.boards_layout import layout_from_config
from controller.service.commands import Command, CommandValidator, Rejection
from controller.service.remote import stiffness_policy_names
from drivers.camera.wire import REASONS, DepthFrame, FrameDecoder, decode_frame, encode_frame
from drivers.can.codec import EmcyCodec, EncoderFbCodec, PressureFbCodec
from drivers.can.link import DROP_REASONS, BoardLink
from sim.faults.fuzz import FuzzStats, random_frames, random_payloads

LAYOUT = layout_from_config(load_config())


class ListBus(can.BusABC):
    """Returns queued frames from ``recv``; records what is sent."""

    def __init__(self) -> None:
        self.rx: list[can.Message] = []
        self.sent = 0
        super().__init__(channel="list")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.rx.pop(0) if self.rx else None), False


def test_boardlink_poll_survives_random_frames_and_accounts_for_each() -> None:
    rng = random.Random(11)
    stats = FuzzStats()
    frames = random_frames(rng, LAYOUT, 6000, error_frames=True, include_controller_ids=True, stats=stats)
    bus = ListBus()
    link = BoardLink(bus, LAYOUT)
    now, fed = 0.0, 0
    while frames:
        k = rng.randrange(1, 40)
        batch, frames = frames[:k], frames[k:]
        bus.rx.extend(batch)
        fed += len(batch)
        now += rng.choice((0.002, 0.002, 0.03, 0.4))  # sometimes long enough to resync counters / lose boards
        link.poll(now)
        if link.encoder is not None:
            assert all(-3.2769 <= x <= 3.2768 for x in link.encoder.q)
        for pr in link.pressure:
            if pr is not None:
                assert -6.5537 <= pr.p_ag_bar <= 6.5535 and -6.5537 <= pr.p_ant_bar <= 6.5535
        for b in link.boards.values():
            assert b.state is None or 0 <= b.state <= 255
    c = link.counters
    assert sum(c[r] for r in DROP_REASONS) + c["rx_ok"] == fed, c
    for r in ("crc", "unexpected_id", "wrong_length", "error_frame"):  # a repeat needs two CRC-valid frames
        assert c[r] > 0, (r, c)
    # only frames whose random payload happened to pass CRC-8 can have been accepted
    assert c["rx_ok"] <= stats.crc_valid, (c["rx_ok"], stats.crc_valid)
    bus.shutdown()
    print(f"\nFUZZ BoardLink.poll: {fed} frames, counters {c}, crc-valid by chance {stats.crc_valid}")


def test_a_single_bit_flip_in_a_valid_frame_is_always_dropped() -> None:
    rng = random.Random(5)
    enc = EncoderFbCodec(LAYOUT.encoder_node_id)
    pfb = PressureFbCodec(LAYOUT.valve[0].node_id)
    em = EmcyCodec(LAYOUT.valve[1].node_id)
    bus = ListBus()
    link = BoardLink(bus, LAYOUT)
    n = 0
    for i in range(3000):
        kind = i % 3
        if kind == 0:
            cid, data = enc.can_id, enc.encode(i & 0xF, 0, *(rng.uniform(-1, 1) for _ in range(3)))
        elif kind == 1:
            cid, data = pfb.can_id, pfb.encode(i & 0xF, 0, rng.uniform(0, 4), rng.uniform(0, 4))
        else:
            cid, data = em.can_id, em.encode(i % 7, 5, i)
        bit = rng.randrange(8 * len(data))
        data[bit // 8] ^= 1 << (bit % 8)
        bus.rx.append(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
        n += 1
    link.poll(1.0)
    assert link.counters["crc"] == n and link.counters["rx_ok"] == 0
    assert link.encoder is None and all(p is None for p in link.pressure)
    bus.shutdown()


def _valid_depth(rng: random.Random) -> bytes:
    counts = np.asarray(rng.choices(range(4000), k=12 * 16), dtype=np.uint16).reshape(12, 16)
    return encode_frame(DepthFrame("cam0", rng.randrange(1 << 32), 1.7e9, 0.001, counts))


def test_depth_decoder_never_raises() -> None:
    rng = random.Random(3)
    dec = FrameDecoder()
    n = 0
    for payload in random_payloads(rng, 2000, max_len=600):
        assert dec.decode(payload) is None
        n += 1
    flips = 0
    for _ in range(1500):
        buf = bytearray(_valid_depth(rng))
        r = rng.random()
        if r < 0.3:
            buf = buf[: rng.randrange(len(buf))]
        elif r < 0.6:
            buf += rng.randbytes(rng.randrange(1, 9))
        else:
            bit = rng.randrange(52 * 8, 8 * len(buf))  # a payload bit: only the CRC-32 can see it
            buf[bit // 8] ^= 1 << (bit % 8)
            flips += 1
            frame, reason = decode_frame(bytes(buf))
            assert frame is None and reason == "crc"
        assert dec.decode(bytes(buf)) is None
        n += 1
    assert dec.accepted == 0 and sum(dec.rejected.values()) == n
    assert set(dec.rejected) <= set(REASONS)
    assert dec.decode(_valid_depth(rng)) is not None  # and it still decodes a good frame
    print(f"\nFUZZ depth decoder: {n} inputs rejected by reason {dict(dec.rejected)}")


def _random_json(rng: random.Random, depth: int = 0) -> Any:
    r = rng.random()
    if depth > 2 or r < 0.3:
        return rng.choice([0, 1, -1, 0.5, 2.5, 1e308, -1e308, math.inf, math.nan, True, None, "", "max",
                           "constant", "x" * 50, 10**30])
    if r < 0.55:
        return [_random_json(rng, depth + 1) for _ in range(rng.randrange(5))]
    keys = ["q", "policy", "pct", "id", "zzz"]
    return {rng.choice(keys): _random_json(rng, depth + 1) for _ in range(rng.randrange(4))}


@pytest.mark.parametrize("seed", [1, 2])
def test_command_validator_never_raises_and_accepts_only_valid(seed: int) -> None:
    rng = random.Random(seed)
    limits = np.array([1.0, 1.0, 1.0])
    policies = stiffness_policy_names()
    v = CommandValidator(limits, policies, rate_hz=1e9, burst=10**9)
    ops = ["move", "stiffness", "stop", "reset", "bogus", ""]
    accepted = 0
    for i in range(4000):
        op = rng.choice(ops)
        if i % 2:
            payload: bytes = rng.randbytes(rng.randrange(0, 80))
        else:
            doc = _random_json(rng)
            if isinstance(doc, dict) and op == "move" and rng.random() < 0.3:
                doc["q"] = [rng.uniform(-1.5, 1.5) for _ in range(3)]
            payload = json.dumps(doc, allow_nan=True).encode()
        out = v.validate(op, payload, float(i))
        assert isinstance(out, (Command, Rejection))
        if isinstance(out, Command):
            accepted += 1
            assert out.op in ("move", "stiffness", "stop", "reset")
            if out.op == "move":
                q = out.args["q"]
                assert q.shape == (3,) and np.all(np.isfinite(q)) and np.all(np.abs(q) <= limits)
            if out.op == "stiffness":
                assert out.args["policy"] in policies
                assert 1.0 <= out.args.get("pct", 50.0) <= 100.0
        else:
            assert out.reason
    assert v.accepted == accepted and v.accepted + v.rejected == 4000
    print(f"\nFUZZ command validator seed {seed}: {accepted} accepted, {v.rejected} rejected")
