"""Zenoh middleware settings (docs/design.md#zenoh, docs/security.md): explicit endpoints, never multicast
scouting, key-expression chunks and endpoints validated."""

from __future__ import annotations

import re
from dataclasses import dataclass

from controller.config.schema import ConfigError, show, spec

#: a key-expression chunk softarm builds keys from (robot, camera name): no wildcard (``*``, ``**``, ``$*``),
#: no separator, none of Zenoh's reserved ``#`` ``?``, nothing a shell or a log would mangle
NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}")
ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_ENDPOINT_RE = re.compile(r"(?P<proto>[a-z]+)/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(?P<port>[0-9]{1,5})")


def check_name(what: str, value: str) -> None:
    """Refuse a name used as one chunk of a key expression unless it is a plain word (``NAME_RE``)."""
    if not NAME_RE.fullmatch(value):
        raise ConfigError(f"{what} = {show(value)}: must be 1-64 letters, digits, '_', '.', '-' (starting with a "
                          "letter, digit or '_'): it is one chunk of every key, so no wildcard '*', '$', no '/', "
                          "'#', '?' or spaces")


def check_endpoint(ep: str, *, listen: bool) -> None:
    """``proto/host:port`` with a known protocol and a port in 1..65535 (0 — any free port — only to listen)."""
    m = _ENDPOINT_RE.fullmatch(ep) if isinstance(ep, str) else None
    if m is None or m["proto"] not in ENDPOINT_PROTOCOLS:
        raise ConfigError(f"endpoint {show(ep)}: must look like tcp/127.0.0.1:7447 (protocol one of "
                          f"{', '.join(ENDPOINT_PROTOCOLS)}, a host, a port)")
    port = int(m["port"])
    if not (0 if listen else 1) <= port <= 65535:
        raise ConfigError(f"endpoint {show(ep)}: port {port} is outside 1..65535")


@dataclass(frozen=True)
class ZenohConfig:
    robot: str = spec("arm1", doc="robot name used in every key: softarm/<robot>/...")
    mode: str = spec("peer", choices=["peer", "client"])
    listen: tuple[str, ...] = spec([], doc="endpoints this process listens on, e.g. tcp/127.0.0.1:7447")
    connect: tuple[str, ...] = spec(["tcp/127.0.0.1:7447"], doc="endpoints this process connects to")
    telemetry_decimation: int = spec(10, lo=1, hi=10000, doc="publish every N-th loop cycle")
    telemetry_queue: int = spec(256, lo=4, hi=100000, doc="bounded drop-oldest queue between loop and publisher")
    config_file: str = spec("", doc="zenoh JSON5 config (usrpwd/TLS identities, access control) merged under "
                                    "ours; the controller refuses to start without one that authenticates "
                                    "peers unless allow_unauthenticated (docs/security.md)")
    allow_unauthenticated: bool = spec(False, doc="DEVELOPMENT ONLY: let the controller run Zenoh without "
                                                  "authentication/ACL (logged loudly; refused on a real CAN bus)")
    gateway: str = spec("process", choices=["process", "thread"],
                        doc="where commands and status queries are parsed and validated: their own process (the "
                            "loop's process receives only fixed-size validated records) or a thread of the "
                            "loop's process (docs/security.md)")

    def validate(self) -> None:
        check_name("robot", self.robot)
        for ep in self.listen:
            check_endpoint(ep, listen=True)
        for ep in self.connect:
            check_endpoint(ep, listen=False)
