"""Opening the configured python-can bus, the same way for virtual, udp_hub, udp_multicast and socketcan.

``udp_multicast`` delivers every frame a process sends back to that process (multicast loopback, which
must stay on for other processes on the same host); :class:`EchoFilterBus` drops those echoes so a node
sees the bus as on real CAN. Use ``udp_multicast`` only inside a network namespace (docs/design.md#buses-on-one-host).
"""

from __future__ import annotations

import ipaddress
import logging
import time
from typing import Any

import can

log = logging.getLogger(__name__)

INTERFACES = ("virtual", "udp_hub", "udp_multicast", "socketcan")
DEFAULT_UDP_GROUP = "239.74.163.2"  # python-can's UdpMulticastBus.DEFAULT_GROUP_IPv4


class EchoFilterBus(can.BusABC):
    """Wraps a bus that echoes its own transmissions and drops each echo once (matched by id and data).

    On CAN each id has exactly one sender, so a received frame equal to one we sent and have not yet seen
    come back is our echo. The pending set is bounded: if echoes stop arriving it is cleared.
    """

    MAX_PENDING = 4096

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self._pending: dict[tuple[int, bytes], int] = {}
        self.echoes_dropped = 0
        super().__init__(channel=getattr(inner, "channel_info", "echo-filter"))
        self.channel_info = f"echo-filtered {getattr(inner, 'channel_info', inner)}"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        key = (msg.arbitration_id, bytes(msg.data))
        pending = self._pending
        if len(pending) >= self.MAX_PENDING:
            pending.clear()
        pending[key] = pending.get(key, 0) + 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        pending = self._pending
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            msg = self.inner.recv(remaining)
            if msg is None:
                return None, False
            if pending:
                key = (msg.arbitration_id, bytes(msg.data))
                n = pending.get(key)
                if n is not None:
                    if n <= 1:
                        del pending[key]
                    else:
                        pending[key] = n - 1
                    self.echoes_dropped += 1
                    continue
            return msg, False

    @property
    def state(self) -> can.BusState:
        return self.inner.state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self.inner.state = new_state

    def fileno(self) -> int:
        return self.inner.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


def _udp_group(channel: str) -> str:
    try:
        if ipaddress.ip_address(channel).is_multicast:
            return channel
    except ValueError:
        pass
    log.info("udp_multicast: channel %r is not a multicast address; using group %s", channel, DEFAULT_UDP_GROUP)
    return DEFAULT_UDP_GROUP


def open_bus(interface: str, channel: str, bitrate: int, *, fd: bool = False, **kw: Any) -> can.BusABC:
    """A python-can bus on ``interface``/``channel`` (classic CAN; ``fd=True``: CAN FD frames allowed).

    ``virtual``: in-process, channel = any name (give each test its own). ``udp_hub``: channel =
    ``HOST:PORT`` of a :class:`~drivers.can.udp_hub.CanHub` (``softarm canhub``), across processes without
    root or multicast. ``udp_multicast``: channel = a
    multicast group (a non-address name maps to python-can's default group), own echoes dropped, extra
    ``port``/``hop_limit`` pass through. ``socketcan``: channel = ifname (can0, vcan0); the bit rate belongs
    to ``ip link set can0 type can bitrate N`` and is only checked against the config by the operator.
    """
    if interface == "virtual":
        return can.Bus(interface="virtual", channel=channel, receive_own_messages=False, **kw)
    if interface == "udp_hub":
        from .udp_hub import UdpHubBus

        return UdpHubBus(channel, **kw)
    if interface == "udp_multicast":
        inner = can.Bus(interface="udp_multicast", channel=_udp_group(channel), fd=False, **kw)
        return EchoFilterBus(inner)
    if interface == "socketcan":
        log.debug("socketcan %s: bitrate %d is set by the OS (ip link), not here", channel, bitrate)
        return can.Bus(interface="socketcan", channel=channel, fd=fd, **kw)
    raise ValueError(f"CAN interface {interface!r}: must be one of {', '.join(INTERFACES)}")
