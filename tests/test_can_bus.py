"""The bus factory and the echo filter that makes udp_multicast look like CAN to its own sender."""

from __future__ import annotations

import itertools

import can
import pytest

from drivers.can import EchoFilterBus, open_bus
from drivers.can.bus import DEFAULT_UDP_GROUP, _udp_group

_channels = itertools.count()


def test_echo_filter_drops_each_own_frame_once_and_passes_others() -> None:
    ch = f"test-can-bus-{next(_channels)}"
    me = EchoFilterBus(can.Bus(interface="virtual", channel=ch, receive_own_messages=True))
    other = open_bus("virtual", ch, 1_000_000)
    try:
        me.send(can.Message(arbitration_id=0x80, data=b"\x01", is_extended_id=False))
        me.send(can.Message(arbitration_id=0x80, data=b"\x01", is_extended_id=False))
        other.send(can.Message(arbitration_id=0x181, data=b"\x02", is_extended_id=False))
        got = me.recv(0.1)
        assert got is not None and got.arbitration_id == 0x181
        assert me.recv(0.0) is None and me.echoes_dropped == 2
        assert other.recv(0.1) is not None  # the others still see what we sent
    finally:
        me.shutdown()
        other.shutdown()


def test_udp_group_from_channel() -> None:
    assert _udp_group("239.1.2.3") == "239.1.2.3"
    assert _udp_group("softarm") == DEFAULT_UDP_GROUP
    assert _udp_group("10.0.0.1") == DEFAULT_UDP_GROUP  # not a multicast address


def test_unknown_interface_is_refused() -> None:
    with pytest.raises(ValueError, match="must be one of"):
        open_bus("pcan", "x", 1_000_000)
