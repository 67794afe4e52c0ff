"""An independent CANopen peer (the ``canopen`` library: NMT master, heartbeat consumer, EMCY consumer,
SYNC producer) drives the simulated boards and reads the controller's SYNC: where the DBC says CiA 301,
a CANopen tool agrees (docs/can-protocol.md)."""

from __future__ import annotations

import itertools
import os
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

canopen = pytest.importorskip("canopen", reason="the CANopen peer needs the 'canopen' package (test extra)")

from controller.config import config_from_dict  # noqa: E402
from drivers.can import BoardLayout, BoardLink, open_bus  # noqa: E402
from drivers.can import protocol as p  # noqa: E402
from drivers.can.codec import EncoderFbCodec, PressureFbCodec  # noqa: E402
from sim.boards.fake_plant import FakePlant  # noqa: E402
from sim.boards.realtime import run_realtime  # noqa: E402

_channels = itertools.count()
NODES = (1, 2, 3, 10)


@pytest.fixture
def peer() -> Iterator[tuple[Any, dict[int, Any], str]]:
    ch = f"test-canopen-{os.getpid()}-{next(_channels)}"
    # a long watchdog, so a heartbeat shows OPERATIONAL before it trips (this peer sends no valve commands)
    cfg = config_from_dict({"bus": {"channel": ch}, "boards": {"watchdog_timeout_ms": 600.0}})
    stop = threading.Event()
    net = canopen.Network()
    net.connect(interface="virtual", channel=ch)  # the peer's own python-can bus, opened by canopen
    nodes = {n: canopen.RemoteNode(n, canopen.ObjectDictionary()) for n in NODES}
    for node in nodes.values():
        net.add_node(node)
    th = threading.Thread(target=run_realtime, kwargs={"cfg": cfg, "stop": stop,
                                                        "plant_factory": lambda c: FakePlant()}, daemon=True)
    th.start()
    try:
        yield net, nodes, ch
    finally:
        stop.set()
        th.join(5.0)
        net.disconnect()


def _wait_state(node: Any, state: str, timeout: float = 1.5) -> str:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        node.nmt.wait_for_heartbeat(timeout=0.5)
        if node.nmt.state == state:
            break
    return str(node.nmt.state)


def _emcy(node: Any, code: int, timeout: float = 2.0) -> Any:
    """The first EMCY with ``code`` in the consumer's log (it may have arrived before we asked)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for e in list(node.emcy.log):
            if e.code == code:
                return e
        time.sleep(0.01)
    return None


def test_canopen_master_runs_the_boards(peer: tuple[Any, dict[int, Any], str]) -> None:
    net, nodes, _ch = peer
    # heartbeat consumer: boot-up then pre-operational, NMT state in byte 0
    for n, node in nodes.items():
        assert _wait_state(node, "PRE-OPERATIONAL") == "PRE-OPERATIONAL", n
    # NMT master: START all
    net.nmt.state = "OPERATIONAL"
    for n, node in nodes.items():
        assert _wait_state(node, "OPERATIONAL") == "OPERATIONAL", n
    # SYNC producer with counter: the boards answer each SYNC, echoing its counter
    echoes: dict[int, list[int]] = {EncoderFbCodec(10).can_id: [], PressureFbCodec(1).can_id: []}

    def on_fb(can_id: int, data: bytearray, _ts: float) -> None:
        echoes[can_id].append(data[1])

    for cid in echoes:
        net.subscribe(cid, on_fb)
    for count in range(1, 8):
        net.sync.transmit(count)
        time.sleep(0.004)
    time.sleep(0.02)
    for cid, got in echoes.items():
        assert got == list(range(1, 8)), (hex(cid), got)
    # no valve commands: each valve board's watchdog trips -> one CiA 301 EMCY 0x8250 (RPDO timeout)
    for n in (1, 2, 3):
        err = _emcy(nodes[n], 0x8250)
        assert err is not None and err.register & 0x11 == 0x11, n
        assert len(err.data) == 5  # 8-byte EMCY: code, register, 5 vendor bytes
    for n in (1, 2, 3):  # CiA 301 error behaviour: a tripped board leaves OPERATIONAL
        assert _wait_state(nodes[n], "PRE-OPERATIONAL") == "PRE-OPERATIONAL", n
    assert nodes[10].nmt.state == "OPERATIONAL" and not nodes[10].emcy.active  # the encoder has no watchdog
    assert all(nodes[n].emcy.active for n in (1, 2, 3))
    # NMT START clears the error: the EMCY consumer sees the error reset (code 0) and empties its list
    net.nmt.state = "OPERATIONAL"
    for n in (1, 2, 3):
        assert _emcy(nodes[n], 0x0000) is not None, n
        assert nodes[n].emcy.active == [], n
    net.nmt.state = "STOPPED"
    for n, node in nodes.items():
        assert _wait_state(node, "STOPPED") == "STOPPED", n


def test_the_controllers_sync_reads_as_cia301_sync(peer: tuple[Any, dict[int, Any], str]) -> None:
    net, _nodes, ch = peer
    seen: list[int] = []
    net.subscribe(p.SYNC_ID, lambda _cid, data, _ts: seen.append(data[0] if data else -1))
    bus = open_bus("virtual", ch, 1_000_000)
    try:
        link = BoardLink(bus, BoardLayout())
        for _ in range(500):
            link.send_sync()
        end = time.monotonic() + 2.0
        while len(seen) < 500 and time.monotonic() < end:
            time.sleep(0.01)
    finally:
        bus.shutdown()
    assert len(seen) == 500 and min(seen) == 1 and max(seen) == 240
    assert all((b - a) % 240 == 1 for a, b in itertools.pairwise(seen))
