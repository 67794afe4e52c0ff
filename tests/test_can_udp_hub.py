"""The ``udp_hub`` CAN medium: datagram codec, forwarding semantics, bad input, a missing hub, config errors."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

import can
import pytest

from controller.config import ConfigError, config_from_dict
from drivers.can import open_bus
from drivers.can.udp_hub import BYE, HEADER, HELLO, CanHub, datagram_kind, decode_frame, encode_frame, parse_endpoint


def _frames() -> list[can.Message]:
    return [can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDEF0, data=bytes(range(8)), is_extended_id=True),
            can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
            can.Message(arbitration_id=0x10, is_remote_frame=True, dlc=4, is_extended_id=False),
            can.Message(arbitration_id=0x0, is_error_frame=True, data=b"\x00" * 8, is_extended_id=False),
            can.Message(arbitration_id=0x55, data=bytes(range(64)), is_fd=True, bitrate_switch=True,
                        is_extended_id=False)]


@pytest.mark.parametrize("msg", _frames(), ids=lambda m: f"{m.arbitration_id:x}")
def test_frame_round_trip(msg: can.Message) -> None:
    back = decode_frame(encode_frame(msg), 12.5, "hub")
    assert back is not None and back.timestamp == 12.5
    assert back.equals(msg, timestamp_delta=None, check_channel=False, check_direction=False)


def test_malformed_datagrams_are_refused() -> None:
    good = encode_frame(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
    bad = [b"", good[:5], good + b"\x00", good[:-1], bytes([2]) + good[1:], good[:1] + bytes([9]) + good[2:],
           good[:2] + bytes([0x40]) + good[3:],  # unknown flag bit
           HEADER.pack(1, 0, 0, 2, 0x800) + b"\x00\x00",  # standard id out of range
           HEADER.pack(1, 0, 0, 65, 1) + bytes(65),  # more than 64 data bytes
           HELLO + b"\x00"]
    for buf in bad:
        assert datagram_kind(buf) is None, buf
        assert decode_frame(buf, 0.0, "hub") is None
    assert datagram_kind(HELLO) == 1 and datagram_kind(BYE) == 2 and decode_frame(HELLO, 0.0, "x") is None


def test_hub_forwards_to_every_other_node_in_order() -> None:
    with CanHub("127.0.0.1:0") as hub:
        a, b, c = (open_bus("udp_hub", hub.channel, 1_000_000) for _ in range(3))
        try:
            _until(lambda: hub.stats()["nodes_now"] == 3)
            for i in range(200):
                a.send(can.Message(arbitration_id=0x100 + (i % 16), data=i.to_bytes(2, "little"),
                                   is_extended_id=False))
            for node in (b, c):
                got = [node.recv(2.0) for _ in range(200)]
                assert [int.from_bytes(m.data, "little") for m in got if m is not None] == list(range(200))
            assert a.recv(0.1) is None  # a node never hears itself
            b.send(can.Message(arbitration_id=0x7, data=b"\x09", is_extended_id=False))
            m = a.recv(2.0)
            assert m is not None and m.arbitration_id == 0x7 and c.recv(2.0) is not None
            c.shutdown()  # says BYE: the hub stops sending to it
            _until(lambda: hub.stats()["nodes_now"] == 2)
        finally:
            for node in (a, b, c):
                node.shutdown()
        _until(lambda: hub.stats()["nodes_now"] == 0)
        st = hub.stats()
    assert st["nodes_joined"] == 3 and st["nodes_left"] == 3 and st["frames_forwarded"] == 2 * 200 + 2


def test_garbage_at_the_hub_and_at_a_node_is_counted_not_raised() -> None:
    with CanHub("127.0.0.1:0") as hub:
        a, b = (open_bus("udp_hub", hub.channel, 1_000_000) for _ in range(2))
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            _until(lambda: hub.stats()["nodes_now"] == 2)
            for junk in (b"\xff" * 3, b"x" * 200, HELLO[:4]):
                raw.sendto(junk, hub.address)
            raw.sendto(b"\x01\x00\x00\x09\x00\x00\x00\x00", b.local_address)
            _until(lambda: hub.stats()["bad_datagrams"] == 3)
            a.send(can.Message(arbitration_id=0x42, data=b"\x01", is_extended_id=False))
            m = b.recv(2.0)  # the stray datagram to b is not from the hub: the connected socket drops it
            assert m is not None and m.arbitration_id == 0x42
            assert hub.stats()["nodes_now"] == 2  # junk never registers a node
        finally:
            raw.close()
            a.shutdown()
            b.shutdown()


def test_node_without_a_hub_raises_a_clear_error() -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    bus = open_bus("udp_hub", f"127.0.0.1:{port}", 1_000_000)
    try:
        time.sleep(0.05)  # the HELLO's ICMP port-unreachable comes back
        with pytest.raises(can.CanOperationError, match="no hub is listening"):
            bus.send(can.Message(arbitration_id=0x1, data=b"", is_extended_id=False))
    finally:
        bus.shutdown()


@pytest.mark.parametrize("channel", ["softarm", "127.0.0.1", "localhost:47400", "127.0.0.1:0", "127.0.0.1:70000"])
def test_bad_hub_channel_is_a_config_error(channel: str) -> None:
    with pytest.raises(ConfigError, match="udp_hub channel"):
        config_from_dict({"bus": {"interface": "udp_hub", "channel": channel}})
    assert parse_endpoint("127.0.0.1:0", any_port=True) == ("127.0.0.1", 0)


def _until(cond: Callable[[], bool], timeout: float = 2.0) -> None:
    t_end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < t_end, "condition not met in time"
        time.sleep(0.01)
