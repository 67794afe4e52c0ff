"""``softarm foxglove``: a Zenoh subscriber (like the monitor) that serves the live view to Foxglove through
the Foxglove SDK's WebSocket server (loopback by default; docs/foxglove.md).

Zenoh callbacks only enqueue; :meth:`FoxgloveBridge.pump` converts (softarm/clients/foxglove_topics.py) and
logs to SDK channels from the caller's thread. Depth frames are many and large: only the newest one is
converted, at most ``depth_hz`` times a second. The telemetry JSON is served as is under its Zenoh key
(``softarm/<robot>/telemetry/state``, …), with the recorder's schemas, beside the derived topics.
"""

from __future__ import annotations

import contextlib
import json
import queue
import threading
import time
from collections import Counter
from typing import Any

from softarm.clients.foxglove_topics import SCHEMAS, FoxgloveTopics, Message, passthrough
from softarm.clients.mcap_schemas import schema_for
from softarm.clients.recorder import declare_viewer

MISSING_SDK = ("softarm foxglove needs the Foxglove SDK (the 'foxglove' extra): "
               "pip install 'softarm[foxglove]'  (or: pip install foxglove-sdk)")


def import_sdk() -> Any:
    """The ``foxglove`` module of foxglove-sdk, or RuntimeError with how to install it."""
    try:
        import foxglove
        from foxglove import Channel  # noqa: F401 - the API this module uses

        if not hasattr(foxglove, "start_server"):
            raise ImportError("foxglove.start_server missing")
    except ImportError as exc:
        raise RuntimeError(f"{MISSING_SDK} ({exc})") from exc
    return foxglove


class FoxgloveBridge:
    """Zenoh samples of one robot → Foxglove channels of one SDK context (and its WebSocket server)."""

    def __init__(self, session: Any, cfg: Any, *, robot: str | None = None, host: str = "127.0.0.1",
                 port: int = 8765, depth_hz: float = 5.0, name: str = "softarm") -> None:
        fox = import_sdk()
        self._fox = fox
        self.topics = FoxgloveTopics(cfg, robot, points_hz=depth_hz)
        self.robot = self.topics.robot
        self.context = fox.Context()
        self.server = fox.start_server(name=name, host=host, port=port, context=self.context)
        self.port = int(self.server.port)
        self.host = host
        self._channels: dict[str, Any] = {}
        self._q: queue.SimpleQueue[tuple[str, bytes, int]] = queue.SimpleQueue()
        self._depth: tuple[str, bytes, int] | None = None
        self._depth_lock = threading.Lock()
        self._depth_period_ns = int(1e9 / depth_hz) if depth_hz > 0 else 0
        self._depth_next_ns = 0
        self.counts: Counter[str] = Counter()
        self.received = 0
        root = f"softarm/{self.robot}"
        # every known topic is advertised before a client can connect: a channel created while a client
        # subscribes can be refused as unknown by the SDK (seen with foxglove-sdk 0.30: "attempted to
        # subscribe to unknown channel"), and Foxglove then lists the topics at once
        for topic, schema in SCHEMAS.items():
            self._channel(topic, schema)
        for tail in ("telemetry/state", "telemetry/loop", "cmd/reply"):
            self._channel(f"{root}/{tail}", schema_for(f"{root}/{tail}"))
        self._subs = [*declare_viewer(session, self.robot, self._on_sample),
                      session.liveliness().declare_subscriber(f"{root}/alive", self._on_alive, history=True)]

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        item = (key, sample.payload.to_bytes(), time.time_ns())
        if "/camera/" in key and key.endswith("/depth"):
            with self._depth_lock:
                self._depth = item  # the newest frame only
            return
        self._q.put(item)

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        key = str(sample.key_expr)
        alive = sample.kind == zenoh.SampleKind.PUT
        self._q.put((key, json.dumps({"key": key, "alive": alive}).encode(), time.time_ns()))

    def _channel(self, topic: str, schema: dict[str, Any]) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = self._fox.Channel(topic, schema=schema, context=self.context)
        return ch

    def _log(self, msg: Message, t_ns: int) -> None:
        topic, schema, doc = msg
        self._channel(topic, schema).log(doc, log_time=t_ns)
        self.counts[topic] += 1

    def handle(self, key: str, payload: bytes, t_ns: int) -> None:
        """Convert and serve one sample (also usable without Zenoh, e.g. replaying a recording)."""
        self.received += 1
        if not (key.endswith("/alive") or ("/camera/" in key and key.endswith("/depth"))):
            p = passthrough(key, payload)
            if p is not None:
                self._log(p, t_ns)
        for m in self.topics.feed(key, payload, t_ns):
            self._log(m, t_ns)

    def pump(self, timeout: float = 0.1) -> int:
        """Serve everything queued (waiting up to ``timeout`` for the first sample); returns how many."""
        n = 0
        with contextlib.suppress(queue.Empty):
            item = self._q.get(timeout=timeout)
            while True:
                self.handle(*item)
                n += 1
                item = self._q.get_nowait()
        now = time.time_ns()
        if now >= self._depth_next_ns:
            with self._depth_lock:
                depth, self._depth = self._depth, None
            if depth is not None:
                self._depth_next_ns = now + self._depth_period_ns
                self.handle(*depth)
                n += 1
        return n

    def close(self) -> None:
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()
        for ch in self._channels.values():
            with contextlib.suppress(Exception):
                ch.close()
        with contextlib.suppress(Exception):
            self.server.stop()
