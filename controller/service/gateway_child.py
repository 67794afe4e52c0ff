"""The command gateway process: the Zenoh command and status endpoints, parsing and validation, off the loop's
process (``zenoh.gateway: process``, the default; docs/security.md "Where inputs are parsed").

Spawned by :class:`controller.service.gateway.GatewayProcess` (a fresh interpreter; its Zenoh session opened
after it starts, as a *client* of the controller's own session with a per-run identity,
controller/service/internal_peer.py). It declares the ``cmd/*`` subscriber and queryable and the ``status``
queryable, drains their FIFO channels every :data:`POLL_S`, bounds and validates each input
(:class:`~controller.service.commands.CommandValidator`, the same code as in one process) and:

- a refused ``put`` is published on ``cmd/reply`` here, a refused ``get`` answered here, both counted by kind;
- an accepted command goes to the loop's process as one fixed-size record (controller/service/gateway_wire.py);
  a ``get`` is answered when the loop's verdict comes back (the loop's process owns the time-out, so a command
  answered "not applied" is never applied), or after :data:`BACKSTOP_S` if the loop's process never answers;
- a status query asks the loop's process for a fresh status record (coalesced: one request answers every query
  waiting for it) and is answered from the shared-memory record, or after :data:`STATUS_WAIT_S` from the last
  one (or an error object) — every query is answered.

The parent's death (EOF on the pipe) ends this process; its death is seen by the parent, which restarts it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import time
from typing import Any

from controller.config import Config, config_from_dict
from controller.perception.child_process import ordinary_scheduling
from controller.service.commands import (
    Command,
    CommandValidator,
    Rejection,
    reply_payload,
    short_op,
)
from controller.service.gateway_wire import (
    MAX_MESSAGE,
    GatewayShm,
    RecordError,
    decode_seq,
    decode_verdict,
    encode_command,
    encode_seq,
)
from controller.service.input_drain import InputCost, drain

log = logging.getLogger(__name__)
POLL_S = 0.002  # how often the channels are drained while inputs arrive
IDLE_POLL_S = 0.01  # ... and after IDLE_AFTER_S without any (idle, measured: 3.8 % -> 1.5 % of a core)
IDLE_AFTER_S = 1.0
CHANNEL_CAPACITY = 256
QUERY_WAIT_S = 1.0  # the loop's process refuses a command it has not applied by then (controller/service/gateway.py)
BACKSTOP_S = QUERY_WAIT_S + 1.0  # a get still waiting then is answered here: the loop's process is not answering
STATUS_WAIT_S = 1.0
STATS_PERIOD_S = 0.2
RX_MAX_MESSAGE = 2 << 20  # no message over 2 MiB is even reassembled for this process (commands are <= 1 KiB)


def helper_endpoints(cfg: Config) -> list[str]:
    """Where a helper process dials, as a Zenoh client: the controller's own listener (wildcards on loopback),
    else its connect endpoints — as the perception process does (controller/perception/process.py)."""
    z = cfg.zenoh
    return [e.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:") for e in z.listen] or list(z.connect)


def policy_names(cfg: Config) -> tuple[str, ...]:
    """The stiffness policies a command may name, in a fixed order (the record carries an index)."""
    import dataclasses

    from controller.config.cforce import StiffnessConfig

    f = {x.name: x for x in dataclasses.fields(StiffnessConfig)}["policy"]
    return tuple(sorted(f.metadata["choices"]))


class GatewayServer:
    """The gateway process's work (also usable in a test with any ``conn``/``shm``)."""

    def __init__(self, cfg: Config, session: Any, conn: Any, shm: GatewayShm) -> None:
        import numpy as np
        import zenoh

        self.cfg, self.session, self.conn, self.shm = cfg, session, conn, shm
        self.policies = policy_names(cfg)
        self.validator = CommandValidator(np.asarray(cfg.robot.joint_limit_rad, dtype=float),
                                          set(self.policies))
        base = f"softarm/{cfg.zenoh.robot}"
        self.status_key = f"{base}/status"
        self.reply_key = f"{base}/cmd/reply"
        fifo = zenoh.handlers.FifoChannel
        self._sub = session.declare_subscriber(f"{base}/cmd/*", fifo(CHANNEL_CAPACITY))
        self._cmd_q = session.declare_queryable(f"{base}/cmd/*", fifo(CHANNEL_CAPACITY))
        self._status_q = session.declare_queryable(self.status_key, fifo(CHANNEL_CAPACITY))
        self._reply_pub = session.declare_publisher(self.reply_key)
        self._json = zenoh.Encoding.APPLICATION_JSON
        self._token = 0
        self._pending: dict[int, tuple[Any, str, str | int | None, float]] = {}  # token -> query, op, id, backstop
        self._status_waiting: list[tuple[Any, int, float]] = []  # query, request it needs, deadline
        self._status_sent = 0  # the newest status request sent
        self._status_have = 0  # the newest status record seen
        self._quit = False
        self._stats_due = 0.0
        self.cost = InputCost(last_input=0.0)  # inputs handled, their longest wall/CPU time, handler errors
        self.forwarded = 0
        self.backstops = 0
        self.status_late = 0

    # ------------------------------------------------------------------ the loop's process
    def _send(self, data: bytes) -> bool:
        try:
            self.conn.send_bytes(data)
            return True
        except (OSError, ValueError):
            self._quit = True  # the loop's process is gone: so are we
            return False

    def _from_parent(self) -> None:
        try:
            while self.conn.poll(0):
                msg = self.conn.recv_bytes(MAX_MESSAGE)
                kind = msg[:1]
                if kind == b"q":
                    self._quit = True
                    return
                if kind == b"V":
                    self._on_verdict(*decode_verdict(msg))
                elif kind == b"s":
                    self._status_have = max(self._status_have, decode_seq(msg))
                    self._answer_status(time.monotonic())
        except RecordError as exc:
            self.cost.errors += 1
            log.warning("gateway: bad record from the loop's process: %s", exc)
        except (EOFError, OSError):
            self._quit = True

    def state(self) -> str:
        """The supervisor state the loop's process last wrote (for a refusal's reply)."""
        return self.shm.read_state() or "unknown"

    # ------------------------------------------------------------------ inputs
    def _validate(self, op: str, payload: Any) -> Command | Rejection:
        return self.validator.validate_zbytes(op, payload, time.monotonic())

    def _on_put(self, sample: Any) -> None:
        op = short_op(str(sample.key_expr).rsplit("/", 1)[-1])
        if op == "reply":
            return
        out = self._validate(op, sample.payload)
        if isinstance(out, Rejection):
            self._reply_pub.put(reply_payload(op, False, out.reason, out.id, self.state()), encoding=self._json)
            return
        if self._send(encode_command(out, 0, self.policies)):
            self.forwarded += 1

    def _on_query(self, query: Any) -> None:
        op = short_op(str(query.key_expr).rsplit("/", 1)[-1])
        if op == "reply":
            return
        out = self._validate(op, query.payload)
        if isinstance(out, Rejection):
            self._reply(query, query.key_expr, reply_payload(op, False, out.reason, out.id, self.state()))
            return
        self._token = self._token % 0xFFFFFFFF + 1
        if not self._send(encode_command(out, self._token, self.policies)):
            self._reply(query, query.key_expr, reply_payload(op, False, "the controller is stopping", out.id,
                                                             self.state()))
            return
        self.forwarded += 1
        self._pending[self._token] = (query, op, out.id, time.monotonic() + BACKSTOP_S)

    def _on_verdict(self, token: int, ok: bool, state: str, reason: str) -> None:
        item = self._pending.pop(token, None)
        if item is None:
            return
        query, op, cid, _ = item
        self._reply(query, query.key_expr, reply_payload(op, ok, reason, cid, state))

    def _on_status(self, query: Any) -> None:
        if self._status_sent <= self._status_have:  # nothing asked for yet that is not answered
            if not self._send(encode_seq(b"S", self._status_sent + 1)):
                self._reply(query, self.status_key,
                            json.dumps({"v": 1, "error": "the controller is stopping"}).encode())
                return
            self._status_sent += 1
        self._status_waiting.append((query, self._status_sent, time.monotonic() + STATUS_WAIT_S))

    def _answer_status(self, now: float) -> None:
        if not self._status_waiting:
            return
        tag, body = self.shm.status.read()
        keep = []
        for query, need, deadline in self._status_waiting:
            if tag >= need and body:
                self._reply(query, self.status_key, body)
            elif now >= deadline:
                self.status_late += 1
                self._reply(query, self.status_key, body or json.dumps(
                    {"v": 1, "error": "status unavailable: the loop's process did not answer in time"}).encode())
            else:
                keep.append((query, need, deadline))
        self._status_waiting = keep

    def _backstop(self, now: float) -> None:
        """Gets the loop's process never answered (it is stuck or gone): answered, never dropped."""
        for token, (query, op, cid, deadline) in list(self._pending.items()):
            if now >= deadline or self._quit:
                del self._pending[token]
                self.backstops += 1
                self._reply(query, query.key_expr, reply_payload(
                    op, False, "the loop's process did not answer in time; the command may or may not be applied",
                    cid, self.state()))

    def _reply(self, query: Any, key: Any, body: bytes) -> None:
        try:
            query.reply(key, body, encoding=self._json)
        except Exception as exc:  # noqa: BLE001 - the querier may be gone; the gateway goes on
            self.cost.errors += 1
            log.debug("query reply failed: %s", exc)

    # ------------------------------------------------------------------ serving
    def stats(self) -> dict[str, Any]:
        v = self.validator
        return {**self.cost.figures(), "pending": len(self._pending), "forwarded": self.forwarded,
                "backstops": self.backstops, "status_late": self.status_late,
                "accepted": v.accepted, "rejected": v.rejected, "rejected_by": dict(v.rejected_by),
                "pid": os.getpid(), "alive_at": time.monotonic()}

    def write_stats(self) -> None:
        with contextlib.suppress(ValueError):
            self.shm.stats.write(json.dumps(self.stats()).encode())

    def serve_once(self, wait_s: float = POLL_S) -> None:
        """One period: the loop's process's messages, every channel (bounded per kind), the time-outs."""
        self._from_parent()
        handlers = ((self._sub, self._on_put, "put"), (self._cmd_q, self._on_query, "get"),
                    (self._status_q, self._on_status, "status"))
        drain(handlers, self.cost, lambda: self._quit)
        now = time.monotonic()
        if self._pending:
            self._backstop(now)
        if self._status_waiting:
            self._answer_status(now)
        if now >= self._stats_due:
            self._stats_due = now + STATS_PERIOD_S
            self.write_stats()
        if not self._quit:
            try:
                self.conn.poll(wait_s)  # the sleep; a verdict or "status ready" ends it early
            except (EOFError, OSError):
                self._quit = True

    def serve(self) -> None:
        while not self._quit:
            busy = self._pending or self._status_waiting or time.monotonic() - self.cost.last_input < IDLE_AFTER_S
            self.serve_once(POLL_S if busy else IDLE_POLL_S)  # a message from the loop's process ends it early
        self._backstop(math.inf)
        self._answer_status(math.inf)
        self.write_stats()

    def close(self) -> None:
        for ent in (self._sub, self._cmd_q, self._status_q, self._reply_pub):
            with contextlib.suppress(Exception):
                ent.undeclare()


def gateway_main(cfg_text: str, shm_name: str, conn: Any, zenoh_config_file: str | None) -> None:
    """Entry point of the gateway process: sends ``r`` once its endpoints are declared, serves until the parent
    sends ``q`` or goes away."""
    import yaml

    from drivers.zenoh_session import open_session

    ordinary_scheduling()  # spawned from a SCHED_FIFO thread it inherits the policy: parsing never preempts the loop
    logging.basicConfig(level=logging.INFO, format="%(asctime)s gateway[%(process)d] %(levelname)s %(message)s")
    cfg = config_from_dict(yaml.safe_load(cfg_text))
    shm = GatewayShm.attach(shm_name)
    session = open_session(mode="client", listen=[], connect=helper_endpoints(cfg), config_file=zenoh_config_file,
                           extra={"transport/link/rx/max_message_size": RX_MAX_MESSAGE})
    server = GatewayServer(cfg, session, conn, shm)
    try:
        server.write_stats()
        conn.send_bytes(b"r")
        server.serve()
    except (EOFError, OSError):
        pass
    finally:
        server.close()
        with contextlib.suppress(Exception):
            session.close()
        shm.close()
