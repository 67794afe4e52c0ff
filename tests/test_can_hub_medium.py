"""The udp_hub as a CAN medium (drivers/can/medium.py): serialisation at the bit rate with worst-case
stuffing, arbitration by id, refusals, drops and bit errors counted, FD only where configured."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

import can
import pytest

from drivers.can import open_bus
from drivers.can.busload import fd_frame_time_bits, frame_bits
from drivers.can.medium import BusMedium
from drivers.can.udp_hub import CanHub

T = TypeVar("T")


def _run(m: BusMedium[T], until: float, step: float = 1e-5) -> list[tuple[float, T]]:
    out: list[tuple[float, T]] = []
    t = 0.0
    while t <= until:
        out += m.due(t)
        t += step
    return out


def test_frames_take_their_worst_case_time_one_after_the_other() -> None:
    m: BusMedium[int] = BusMedium(1_000_000)
    for i in range(10):
        assert m.submit(0x100 + i, 8, i, 0.0) is None
    got = _run(m, 0.002)
    assert [x for _, x in got] == list(range(10))
    # each 8-byte frame is 135 bit = 135 us on the wire; the k-th is out after k x 135 us, exactly
    for k, (t, _) in enumerate(got, start=1):
        assert t == pytest.approx(k * 135e-6, abs=1e-12)
    assert m.counters.busy_s == pytest.approx(10 * frame_bits(8) / 1e6)


def test_competing_frames_go_out_by_arbitration_not_arrival() -> None:
    m: BusMedium[str] = BusMedium(1_000_000)
    m.submit(0x700, 4, "hb", 0.0)  # on the wire first: the bus was idle
    for cid, name in ((0x283, "p3"), (0x203, "cmd3"), (0x18A, "enc"), (0x081, "emcy"), (0x080, "sync")):
        m.submit(cid, 2, name, 1e-6)  # all arrive while the heartbeat is on the wire
    m.submit(0x085, 8, "ext-base0", 1e-6, extended=True)  # an extended id whose base id (bits 28..18) is 0
    order = [x for _, x in _run(m, 0.003)]
    assert order[0] == "hb"
    # the extended frame's base id (0x085 >> 18 = 0) is lowest, so it wins over every standard id here
    assert order[1:] == ["ext-base0", "sync", "emcy", "enc", "cmd3", "p3"]
    m2: BusMedium[str] = BusMedium(1_000_000)
    m2.submit(0x7FF, 0, "busy", 0.0)
    m2.submit(0x123, 0, "std", 1e-6)
    m2.submit(0x123 << 18, 0, "ext", 1e-6, extended=True)  # same base id: standard wins (IDE bit)
    assert [x for _, x in _run(m2, 0.001)] == ["busy", "std", "ext"]


def test_what_classic_can_cannot_carry_is_refused_and_counted() -> None:
    m: BusMedium[int] = BusMedium(1_000_000)
    assert m.submit(0x100, 12, 1, 0.0) == "refused_too_long"
    assert m.submit(0x100, 8, 2, 0.0, fd=True) == "refused_fd"  # no FD on a classic medium
    fd: BusMedium[int] = BusMedium(1_000_000, fd_data_bitrate=5_000_000)
    assert fd.submit(0x100, 13, 3, 0.0, fd=True) == "refused_fd"  # no FD DLC encodes 13 bytes
    assert fd.submit(0x100, 12, 4, 0.0, fd=True) is None
    assert m.counters.refused_too_long == 1 and m.counters.refused_fd == 1 and fd.counters.refused_fd == 1
    (t, x), = _run(fd, 0.001)
    assert x == 4 and t == pytest.approx(fd_frame_time_bits(12, 1_000_000, 5_000_000) / 1e6, abs=1e-12)


def test_a_full_queue_drops_and_counts() -> None:
    m: BusMedium[int] = BusMedium(1_000_000, queue_limit=100)
    results = [m.submit(0x100, 8, i, 0.0) for i in range(150)]
    assert results.count("dropped_queue_full") == 50 == m.counters.dropped_queue_full
    assert len(_run(m, 0.05, step=1e-4)) == 100 and m.counters.max_queue == 100


def test_bit_errors_are_retransmitted_and_counted() -> None:
    m: BusMedium[int] = BusMedium(1_000_000, bit_error_rate=1e-3, seed=3)
    for i in range(200):
        m.submit(0x100, 8, i, 0.0)
    got = [x for _, x in _run(m, 0.1, step=1e-4)]
    assert sorted(got) == list(range(200))  # every frame arrives, retransmitted after an error
    # P(frame error) = 1 - (1 - 1e-3)^135 = 12.6 %: about 29 errors for 200 frames (+ retransmissions)
    assert 10 <= m.counters.bit_errors <= 60
    assert m.counters.busy_s > 200 * 135e-6


def _until(pred: Callable[[], bool], timeout: float = 5.0) -> None:
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.01)


def test_the_hub_at_1_mbit_carries_no_more_than_the_bus_and_accounts_for_a_burst() -> None:
    with CanHub("127.0.0.1:0", bitrate=1_000_000, capture=10_000) as hub:
        a, b = open_bus("udp_hub", hub.channel, 1_000_000), open_bus("udp_hub", hub.channel, 1_000_000)
        try:
            _until(lambda: hub.stats()["nodes_now"] == 2)
            n = 2000
            t0 = time.monotonic()
            for i in range(n):
                a.send(can.Message(arbitration_id=0x200 + i % 16, data=bytes(8), is_extended_id=False))
            a.send(can.Message(arbitration_id=0x100, data=bytes(12), is_extended_id=False, check=False))
            got = 0
            t_last = t0
            while got < n:
                m = b.recv(2.0)
                if m is None:
                    break
                got += 1
                t_last = time.monotonic()
            st = hub.stats()
            wire = hub.captured_messages()
        finally:
            a.shutdown()
            b.shutdown()
    wire_s = n * frame_bits(8) / 1e6  # 0.27 s: what 1 Mbit/s carries
    assert t_last - t0 >= 0.95 * wire_s, (t_last - t0, wire_s)  # never faster than the bus
    assert st["refused_too_long"] == 1  # the 12-byte classic frame
    # every frame either crossed the wire or is counted where it was dropped
    lost = n - got
    assert lost == st["dropped_kernel"] + st["medium_dropped_queue_full"] + b.rx_dropped, (lost, st)  # type: ignore[attr-defined]
    assert st["medium_frames_on_wire"] == got + b.rx_dropped  # type: ignore[attr-defined]
    # the wire log: every frame on the wire, in bus order, at least one frame time apart (135 us at 8 bytes)
    assert len(wire) == st["medium_frames_on_wire"]
    gaps = [b.timestamp - a.timestamp for a, b in zip(wire, wire[1:], strict=False)]
    assert min(gaps) >= frame_bits(8) / 1e6 - 1e-9
