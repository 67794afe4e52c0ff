"""A forged feedback frame (valid CRC by chance — about 1 in 256 random payloads — or by a rogue node) must not
make the real board's replies look old (issue 14: the soak's "encoder feedback stale (102 ms)" under CAN fuzz).

The cause was the late-reply bookkeeping: a reply echoing a SYNC far from the newest one is counted late, and it
moved the link's "last counter seen" forward whenever the echo was up to half the counter range *ahead* of it —
so a random echo ahead of the newest SYNC put the last counter in the future, and every genuine reply after it
was refused as "older than the last accepted reply" until the feedback timed out."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import can
import pytest

from drivers.can import BoardLayout, BoardLink, NmtCommand, open_bus
from drivers.can import protocol as p
from drivers.can.codec import EncoderFbCodec, PressureFbCodec
from sim.boards import SimBoards
from sim.boards.fake_plant import FakePlant

_channels = itertools.count()
DT = 0.002


@pytest.fixture
def wired() -> Iterator[tuple[BoardLink, SimBoards, can.BusABC]]:
    ch = f"test-forged-echo-{next(_channels)}"
    buses = [open_bus("virtual", ch, 1_000_000) for _ in range(3)]
    layout = BoardLayout()
    link, sim = BoardLink(buses[0], layout), SimBoards(buses[1], FakePlant(), layout)
    yield link, sim, buses[2]
    for b in buses:
        b.shutdown()


def _cycles(link: BoardLink, sim: SimBoards, t: float, n: int) -> float:
    for _ in range(n):
        link.poll(t)
        link.send_setpoints([1.0, 2.0, 3.0], [0.5, 1.5, 2.5])
        link.send_sync(t)
        sim.process(t)
        t += DT
    link.poll(t)
    return t


@pytest.mark.parametrize("ahead", [2, 30, 60, 119])
@pytest.mark.parametrize("which", ["encoder", "pressure"])
def test_a_forged_echo_ahead_of_the_newest_sync_does_not_stale_the_real_feedback(
        wired: tuple[BoardLink, SimBoards, can.BusABC], ahead: int, which: str) -> None:
    link, sim, raw = wired
    sim.process(0.0)
    link.send_nmt(NmtCommand.START)
    t = _cycles(link, sim, 0.0, p.SYNC_MODULO + 10)  # every counter has been sent once: any echo is "known"
    assert link.feedback_fresh(t)
    k = link.sync_counter
    echo = (k - 1 + ahead) % p.SYNC_MODULO + 1
    if which == "encoder":
        codec = EncoderFbCodec(BoardLayout().encoder_node_id)
        raw.send(can.Message(arbitration_id=codec.can_id, data=codec.encode(echo, 0, 0.1, 0.1, 0.1),
                             is_extended_id=False))
    else:
        pcodec = PressureFbCodec(BoardLayout().valve[0].node_id)
        raw.send(can.Message(arbitration_id=pcodec.can_id, data=pcodec.encode(echo, 0, 1.0, 1.0),
                             is_extended_id=False))
    base = link.counters.copy()
    worst = 0.0
    for _ in range(150):  # 300 ms: longer than any feedback timeout
        t = _cycles(link, sim, t, 1)
        worst = max(worst, link.encoder_age(t), *(link.pressure_age(j, t) for j in range(3)))
    assert worst < 0.01, (worst, {k_: v - base[k_] for k_, v in link.counters.items() if v != base[k_]})
    assert link.counters["stale_encoder"] == base["stale_encoder"]
    assert link.counters["stale_pressure"] == base["stale_pressure"]
