"""CAN bus and board configuration (docs/design.md#can-bus)."""

from __future__ import annotations

from dataclasses import dataclass

from controller.config.schema import ConfigError, spec


@dataclass(frozen=True)
class BusConfig:
    interface: str = spec("virtual", choices=["virtual", "udp_hub", "udp_multicast", "socketcan"])
    channel: str = spec("softarm", doc="virtual channel name, socketcan ifname (can0/vcan0), udp_hub HOST:PORT "
                                       "or udp_multicast group")
    bitrate: int = spec(1_000_000, choices=[125_000, 250_000, 500_000, 1_000_000], unit="bit/s")
    load_budget: float = spec(0.75, lo=0.05, hi=1.0, doc="refuse configurations whose worst-case load exceeds it")
    fd: bool = spec(False, doc="CAN FD with bit-rate switch for the cyclic frames (socketcan with an FD "
                               "controller, or udp_hub started with --fd; docs/can-protocol.md)")
    fd_data_bitrate: int = spec(5_000_000, choices=[2_000_000, 4_000_000, 5_000_000, 8_000_000], unit="bit/s",
                                doc="CAN FD data-phase bit rate (with bus.fd)")

    def validate(self) -> None:
        if self.fd and self.interface == "udp_multicast":
            raise ConfigError("bus.fd: udp_multicast is set up classic here; use udp_hub, socketcan or virtual")
        if self.interface == "udp_hub":
            from drivers.can.udp_hub import parse_endpoint

            try:
                parse_endpoint(self.channel)
            except ValueError as e:
                raise ConfigError(str(e)) from None


@dataclass(frozen=True)
class ValveBoardConfig:
    """One valve/pressure board drives the agonist/antagonist pair of one joint."""

    node_id: int = spec(1, lo=1, hi=127)
    joint: int = spec(0, lo=0, hi=2)
    safe_pressure_bar: tuple[float, float] = spec([1.5, 1.5], lo=0.0, hi=10.0, unit="bar",
                                                  doc="agonist, antagonist pressure on watchdog/stop")
    feedback_divider: int = spec(1, lo=1, hi=100, doc="send pressure feedback every N-th SYNC")


@dataclass(frozen=True)
class BoardsConfig:
    valve: tuple[ValveBoardConfig, ...] = spec(
        [ValveBoardConfig(1, 0), ValveBoardConfig(2, 1), ValveBoardConfig(3, 2)], length=3
    )
    encoder_node_id: int = spec(10, lo=1, hi=127)
    heartbeat_period_ms: float = spec(100.0, lo=10.0, hi=5000.0, unit="ms")
    heartbeat_timeout_ms: float = spec(350.0, lo=20.0, hi=20000.0, unit="ms")
    watchdog_timeout_ms: float = spec(50.0, lo=2.0, hi=5000.0, unit="ms",
                                      doc="board goes to safe pressures without a valid command this long")
    feedback_timeout_ms: float = spec(20.0, lo=1.0, hi=1000.0, unit="ms",
                                      doc="controller treats feedback older than this as stale")

    def validate(self) -> None:
        ids = [b.node_id for b in self.valve] + [self.encoder_node_id]
        if len(set(ids)) != len(ids):
            raise ConfigError(f"node ids {ids}: every board needs its own node id")
        joints = sorted(b.joint for b in self.valve)
        if joints != [0, 1, 2]:
            raise ConfigError(f"valve[*].joint = {joints}: each joint 0, 1, 2 needs exactly one valve board")
        if self.heartbeat_timeout_ms <= self.heartbeat_period_ms:
            raise ConfigError(
                f"heartbeat_timeout_ms = {self.heartbeat_timeout_ms}: must exceed heartbeat_period_ms "
                f"= {self.heartbeat_period_ms}"
            )
