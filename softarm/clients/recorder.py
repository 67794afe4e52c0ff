"""Recording Zenoh traffic to MCAP (``softarm record``): one channel per key, JSON with a JSON Schema.

Files are chunked (zstd) and :meth:`McapRecorder.write` finishes the open chunk and flushes the file every
``flush_s`` seconds, so a recorder killed mid-write (SIGKILL, power cut after the page cache reached the
disk) leaves every chunk before the last flush readable: the file lacks its summary and footer, which a
seeking reader (and Foxglove's fast path) wants, but the records are all there in order.
:func:`read_messages` reads such a file front to back and stops cleanly at the torn end;
:func:`recover` rewrites what it could read into a finished, indexed file.

Payloads are stored as they are published, except that non-standard JSON (``NaN``/``Infinity``, which
``json.dumps`` emits for a float NaN; older telemetry did) is rewritten with ``null`` so any JSON parser (Foxglove's)
reads it, anything that is not a JSON object goes to ``softarm.RawPayload`` (base64), and depth frames
(``--depth``) become ``foxglove.RawImage`` (16UC1, counts; ``depth_unit_m`` in the channel metadata).
"""

from __future__ import annotations

import base64
import contextlib
import json
import logging
import math
import queue
import struct
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from softarm.clients.mcap_schemas import RAW, schema_for

log = logging.getLogger(__name__)
PROFILE = ""  # plain JSON channels (no ROS profile)


def _finite(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, list):
        return [_finite(v) for v in x]
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    return x


def to_json_message(key: str, payload: bytes) -> tuple[bytes, bool]:
    """(standard JSON bytes, True) for a JSON object payload, else (RawPayload JSON, False)."""
    try:
        doc = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        why = f"not JSON: {exc}"
    else:
        if isinstance(doc, dict):
            if b"NaN" in payload or b"Infinity" in payload:
                return json.dumps(_finite(doc), separators=(",", ":")).encode(), True
            return bytes(payload), True
        why = f"a JSON {type(doc).__name__}, not an object"
    raw = {"key": key, "size": len(payload), "base64": base64.b64encode(payload).decode(), "why": why}
    return json.dumps(raw, separators=(",", ":")).encode(), False


def depth_message(payload: bytes) -> tuple[bytes, dict[str, str], int] | None:
    """(``foxglove.RawImage`` JSON, channel metadata, capture time in Unix ns) of a softarm depth frame;
    None when the frame does not decode."""
    from drivers.camera.wire import decode_frame

    frame, _ = decode_frame(payload)
    if frame is None:
        return None
    ns = int(round(frame.stamp * 1e6)) * 1000  # a float64 Unix time is good to about a microsecond
    sec, nsec = divmod(ns, 1_000_000_000)
    msg = {"timestamp": {"sec": sec, "nsec": nsec},
           "frame_id": frame.camera, "width": frame.width, "height": frame.height, "encoding": "16UC1",
           "step": 2 * frame.width, "data": base64.b64encode(frame.counts.astype("<u2").tobytes()).decode()}
    meta = {"depth_unit_m": format(frame.depth_unit_m, ".7g"), "camera": frame.camera}  # a float32 on the wire
    return json.dumps(msg, separators=(",", ":")).encode(), meta, ns


class McapRecorder:
    """Writes (key, payload, time) to an MCAP file; not thread-safe (one writer thread)."""

    def __init__(self, path: str | Path, *, flush_s: float = 1.0, chunk_size: int = 256 * 1024,
                 metadata: dict[str, str] | None = None) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self._f: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library="softarm record")
        if metadata:
            self._w.add_metadata("softarm", metadata)
        self.flush_s = flush_s
        self._next_flush = time.monotonic() + flush_s
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._seq: Counter[int] = Counter()
        self.counts: Counter[str] = Counter()
        self.raw = 0
        self.flushes = 0
        self.closed = False

    def _schema_id(self, schema: dict[str, Any]) -> int:
        name = str(schema["title"])
        if name not in self._schemas:
            self._schemas[name] = self._w.register_schema(name, "jsonschema", json.dumps(schema).encode())
        return self._schemas[name]

    def _channel(self, topic: str, schema: dict[str, Any], metadata: dict[str, str] | None = None) -> int:
        ck = (topic, str(schema["title"]))
        if ck not in self._channels:
            self._channels[ck] = self._w.register_channel(topic, "json", self._schema_id(schema), metadata or {})
        return self._channels[ck]

    def write(self, key: str, payload: bytes, log_time_ns: int | None = None) -> None:
        """Record one sample of ``key`` received at ``log_time_ns`` (Unix ns; now when None)."""
        t = time.time_ns() if log_time_ns is None else log_time_ns
        publish = t
        schema = schema_for(key)
        meta: dict[str, str] | None = None
        if schema["title"] == "foxglove.RawImage":
            out = depth_message(payload)
            if out is None:
                data, ok = to_json_message(key, payload)
                ok = False
            else:
                data, meta, publish = out
                ok = True
        else:
            data, ok = to_json_message(key, payload)
        if not ok:
            self.raw += 1
            schema = RAW
            key = f"{key}#raw"
        ch = self._channel(key, schema, meta)
        self._seq[ch] += 1
        self._w.add_message(ch, log_time=t, data=data, publish_time=publish, sequence=self._seq[ch])
        self.counts[key] += 1
        self.maybe_flush()

    def write_message(self, topic: str, schema: dict[str, Any], doc: dict[str, Any],
                      log_time_ns: int | None = None) -> None:
        """Record a message built here (the Foxglove topics of softarm/clients/foxglove_topics.py)."""
        t = time.time_ns() if log_time_ns is None else log_time_ns
        ch = self._channel(topic, schema)
        self._seq[ch] += 1
        data = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()
        self._w.add_message(ch, log_time=t, data=data, publish_time=t, sequence=self._seq[ch])
        self.counts[topic] += 1
        self.maybe_flush()

    def maybe_flush(self) -> None:
        now = time.monotonic()
        if now >= self._next_flush:
            self._next_flush = now + self.flush_s
            self.flush()

    def flush(self) -> None:
        """Finish the open chunk and hand everything to the OS (a SIGKILL after this loses nothing)."""
        self._w.flush()
        self.flushes += 1

    def close(self) -> None:
        """Write the summary, indexes and footer: a finished file any MCAP reader opens directly."""
        if self.closed:
            return
        self.closed = True
        self._w.finish()
        self._f.close()


def read_messages(path: str | Path) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_time_ns, data) front to back, also from a file whose writer died mid-write.

    Reading stops at the first record that is cut off (the tail after the writer's last flush).
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    channels: dict[int, str] = {}
    with open(path, "rb") as f:
        records = StreamReader(f, validate_crcs=True).records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                return
            except (McapError, EOFError, struct.error, ValueError, OSError) as exc:  # the torn tail
                log.info("%s: stopped at a truncated record (%s)", path, type(exc).__name__)
                return
            if isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, Message):
                yield channels.get(rec.channel_id, "?"), rec.log_time, rec.data


def recover(src: str | Path, dst: str | Path) -> int:
    """Rewrite every readable message of ``src`` (e.g. a killed recording) into a finished ``dst``."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import CompressionType, Writer

    n = 0
    with open(src, "rb") as fi, open(dst, "wb") as fo:
        w = Writer(fo, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library="softarm record --recover")
        schema_map: dict[int, int] = {}
        chan_map: dict[int, int] = {}
        records = StreamReader(fi).records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except (McapError, EOFError, struct.error, ValueError, OSError):
                break
            if isinstance(rec, Schema):
                schema_map[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                chan_map[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                      schema_map.get(rec.schema_id, 0), rec.metadata)
            elif isinstance(rec, Message) and rec.channel_id in chan_map:
                w.add_message(chan_map[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                n += 1
        w.finish()
    return n


def subscription_keys(robot: str) -> list[str]:
    """What a viewer subscribes to, key by key rather than ``softarm/<robot>/**``: an access-controlled
    controller (docs/security.md) admits a subscriber only on key expressions its rules name, and denies a
    broader one outright (seen: a ``**`` recorder got nothing from the authenticated demo). Keys this
    identity may not see (operators' commands, depth for non-cameras) simply deliver nothing."""
    root = f"softarm/{robot}"
    return [f"{root}/telemetry/**", f"{root}/cmd/reply", f"{root}/perception/**", f"{root}/camera/*/depth"]


def declare_viewer(session: Any, robot: str, callback: Any) -> list[Any]:
    """Subscribers on :func:`subscription_keys` plus the operators' commands (``cmd/*`` without the reply,
    which has its own subscriber: a sample is never delivered twice)."""
    reply = f"softarm/{robot}/cmd/reply"

    def commands(sample: Any) -> None:
        if str(sample.key_expr) != reply:
            callback(sample)

    return [*(session.declare_subscriber(k, callback) for k in subscription_keys(robot)),
            session.declare_subscriber(f"softarm/{robot}/cmd/*", commands)]


class ZenohCapture:
    """Subscribes to the robot's keys (:func:`subscription_keys`, and the liveliness token) and hands samples
    to a recorder.

    Zenoh callbacks only enqueue (they must not wait on disk); :meth:`pump` writes from the caller's thread.
    Depth frames are skipped unless ``depth`` is True.
    """

    def __init__(self, session: Any, robot: str, recorder: McapRecorder, *, depth: bool = False,
                 topics: Any = None) -> None:
        self.recorder = recorder
        self.depth = depth
        self.topics = topics  # a FoxgloveTopics: also record the Foxglove view's topics (same layout)
        self.derive_errors = 0
        self.skipped_depth = 0
        self._q: queue.SimpleQueue[tuple[str, bytes, int]] = queue.SimpleQueue()
        root = f"softarm/{robot}"
        self._subs = [*declare_viewer(session, robot, self._on_sample),
                      session.liveliness().declare_subscriber(f"{root}/alive", self._on_alive, history=True)]

    def _on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        if not self.depth and "/camera/" in key and key.endswith("/depth"):
            self.skipped_depth += 1
            return
        self._q.put((key, sample.payload.to_bytes(), time.time_ns()))

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        key = str(sample.key_expr)
        alive = sample.kind == zenoh.SampleKind.PUT
        self._q.put((key, json.dumps({"key": key, "alive": alive}).encode(), time.time_ns()))

    def pump(self, timeout: float = 0.1) -> int:
        """Write everything queued (waiting up to ``timeout`` for the first sample); returns how many."""
        n = 0
        try:
            item = self._q.get(timeout=timeout)
        except queue.Empty:
            self.recorder.maybe_flush()
            return 0
        while True:
            self.recorder.write(item[0], item[1], item[2])
            if self.topics is not None:
                try:
                    for topic, schema, doc in self.topics.feed(item[0], item[1], item[2]):
                        self.recorder.write_message(topic, schema, doc, item[2])
                except ValueError:  # e.g. a NaN the converter let through: the raw sample is recorded anyway
                    self.derive_errors += 1
            n += 1
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                return n

    def close(self) -> None:
        for s in self._subs:
            with contextlib.suppress(Exception):  # the session may be closed already
                s.undeclare()
        while self.pump(0.0):
            pass
