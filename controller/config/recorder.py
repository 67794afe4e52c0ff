"""Flight recorder settings: how much full-rate state the service keeps and where a fault's dump goes."""

from __future__ import annotations

from dataclasses import dataclass

from controller.config.schema import spec


@dataclass(frozen=True)
class FlightRecorderConfig:
    enabled: bool = spec(True, doc="keep a ring buffer of recent full-rate state and dump it on a fault")
    dir: str = spec("flight", doc="dump directory (relative: to the working directory, /var/lib/softarm "
                                  "under systemd)")
    pre_s: float = spec(5.0, lo=0.0, hi=120.0, unit="s", doc="seconds kept before a fault")
    post_s: float = spec(2.0, lo=0.0, hi=60.0, unit="s", doc="seconds still recorded after a fault")
    max_dumps: int = spec(50, lo=1, hi=100000, doc="oldest dumps are deleted beyond this many")
