"""Zenoh middleware settings (docs/design.md#zenoh): explicit loopback endpoints, never multicast scouting."""

from __future__ import annotations

from dataclasses import dataclass

from controller.config.schema import ConfigError, spec


@dataclass(frozen=True)
class ZenohConfig:
    robot: str = spec("arm1", doc="robot name used in every key: softarm/<robot>/...")
    mode: str = spec("peer", choices=["peer", "client"])
    listen: tuple[str, ...] = spec([], doc="endpoints this process listens on, e.g. tcp/127.0.0.1:7447")
    connect: tuple[str, ...] = spec(["tcp/127.0.0.1:7447"], doc="endpoints this process connects to")
    telemetry_decimation: int = spec(10, lo=1, hi=10000, doc="publish every N-th loop cycle")
    telemetry_queue: int = spec(256, lo=4, hi=100000, doc="bounded drop-oldest queue between loop and publisher")
    config_file: str = spec("", doc="optional zenoh JSON5 config (TLS, access control) merged under ours")

    def validate(self) -> None:
        if "/" in self.robot or not self.robot:
            raise ConfigError(f"robot = {self.robot!r}: must be a non-empty name without '/'")
        for ep in (*self.listen, *self.connect):
            if "/" not in ep:
                raise ConfigError(f"endpoint {ep!r}: must look like tcp/127.0.0.1:7447")
