"""The one way this project opens a Zenoh session (docs/design.md#zenoh).

Multicast scouting is always disabled and every endpoint is explicit, so nothing ever leaves the machine
unless an operator configures an endpoint that does. Open sessions only after the process has started
(never inherit one across ``fork``; use the ``spawn`` start method for helpers).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def make_config(
    *,
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (DEFAULT_ENDPOINT,),
    config_file: str | Path | None = None,
    extra: dict[str, Any] | None = None,
) -> Any:
    """A ``zenoh.Config`` with scouting off and the given endpoints; ``config_file`` (JSON5) is loaded first."""
    import zenoh

    cfg = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    for key, value in (extra or {}).items():
        cfg.insert_json5(key, json.dumps(value))
    return cfg


def open_session(
    *,
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (DEFAULT_ENDPOINT,),
    config_file: str | Path | None = None,
    extra: dict[str, Any] | None = None,
) -> Any:
    import zenoh

    return zenoh.open(make_config(mode=mode, listen=listen, connect=connect, config_file=config_file,
                                  extra=extra))


def free_tcp_port() -> int:
    """A currently free loopback TCP port (tests and the demo pick their own Zenoh endpoint with it)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
