"""The service's Zenoh face: telemetry publisher, command subscriber/queryable, status queryable, liveliness.

Keys under ``softarm/<robot>/`` (payloads in docs/telemetry.md): ``telemetry/state``, ``telemetry/loop``
(published by :class:`~controller.service.telemetry.TelemetryPublisher` from its own thread), ``status``
(queryable: the service's status as JSON), ``alive`` (liveliness token), ``cmd/<op>`` (a ``put`` is
answered on ``cmd/reply``; a ``get`` with the command as payload is answered in the query reply, after
the loop has applied it).

With ``zenoh.gateway: process`` (the default for a service run by ``softarm controller``) the command and
status endpoints live in the command gateway process instead (controller/service/gateway.py): this class is
then given that ``gateway`` and only publishes telemetry and holds the liveliness token; the counters it
publishes (refusals by kind, the gateway's figures) come from the gateway process.

In one process (``zenoh.gateway: thread``, a caller's own session, the lock-step demo): no Python runs on a
Zenoh thread. The subscriber and the queryables hand their samples and queries to
bounded Zenoh FIFO channels (Rust, no GIL); one *gateway* thread of ours drains them every
:data:`POLL_S`, validates, submits to the loop and answers. The reason is the GIL: a Zenoh runtime thread
is an ordinary (SCHED_OTHER) thread, and one that is preempted by another process while it holds the GIL
for a callback stalls the SCHED_FIFO loop thread for a whole scheduler timeslice (milliseconds). The
gateway thread runs SCHED_FIFO just below the loop (``gateway_rt_priority``), like the telemetry
publisher, so its short GIL bursts cannot be preempted that way, and a query waiting for the loop's
verdict never blocks it (pending queries are answered when their slot is filled, or after
:data:`QUERY_WAIT_S`). docs/control.md "GIL" has the measurements.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import threading
import time
from typing import Any

from controller.config.cforce import StiffnessConfig
from controller.service.commands import Command, CommandValidator, Rejection, reply_payload, short_op
from controller.service.input_drain import InputCost, drain
from controller.service.service import ControllerService, ReplySlot
from controller.service.telemetry import TelemetryPublisher, keys

log = logging.getLogger(__name__)
QUERY_WAIT_S = 1.0  # how long a command query waits for the loop to apply the command
POLL_S = 0.002  # the gateway thread's period: what a command waits at most before it is validated
CHANNEL_CAPACITY = 256  # samples/queries Zenoh holds for the gateway (a flood back-pressures Zenoh, not the loop)


def stiffness_policy_names() -> set[str]:
    import dataclasses

    f = {x.name: x for x in dataclasses.fields(StiffnessConfig)}["policy"]
    return set(f.metadata["choices"])


class RemoteInterface:
    def __init__(self, service: ControllerService, session: Any, *, robot: str | None = None,
                 loop_period_s: float = 1.0, validator: CommandValidator | None = None,
                 publisher_rt_priority: int = 0, gateway_rt_priority: int | None = None,
                 gateway: Any = None) -> None:
        """``gateway_rt_priority``: SCHED_FIFO priority of the gateway thread (None: the publisher's);
        ``gateway``: a started :class:`~controller.service.gateway.GatewayProcess` serving the commands and
        status (then nothing here declares them and no gateway thread runs)."""
        import zenoh

        self.service = service
        self.session = session
        robot = robot or service.cfg.zenoh.robot
        self.keys = keys(robot)
        self.validator = validator or CommandValidator(service.arm.limits, stiffness_policy_names())
        self.publisher = TelemetryPublisher(session, robot, service.telemetry, self._loop_info, loop_period_s,
                                            replies=service.replies, rt_priority=publisher_rt_priority)
        self.external = gateway
        cmd_keys = f"{self.keys['cmd']}/*"
        fifo = zenoh.handlers.FifoChannel
        self._sub: Any = None
        self._cmd_q: Any = None
        self._status_q: Any = None
        if gateway is None:
            self._sub = session.declare_subscriber(cmd_keys, fifo(CHANNEL_CAPACITY))
            self._cmd_q = session.declare_queryable(cmd_keys, fifo(CHANNEL_CAPACITY))
            self._status_q = session.declare_queryable(self.keys["status"], fifo(CHANNEL_CAPACITY))
        self._token = session.liveliness().declare_token(self.keys["alive"])
        self._json = zenoh.Encoding.APPLICATION_JSON
        self._pending: list[tuple[Any, str, Command, ReplySlot, float]] = []
        self._gateway_prio = publisher_rt_priority if gateway_rt_priority is None else gateway_rt_priority
        self._stop = threading.Event()
        # inputs (puts, gets, status queries) handled and the longest one: wall time (includes the loop
        # preempting the gateway) and the gateway thread's CPU time — it can hold the GIL only while it runs, so
        # that is the bound on the stall an input can cause the loop (which takes the GIL back after one switch
        # interval in any case); per kind too
        self.cost = InputCost()
        self._gateway = threading.Thread(target=self._serve, name="softarm-gateway", daemon=True)
        self.publisher.start()
        if gateway is None:
            self._gateway.start()

    def _loop_info(self) -> dict[str, Any]:
        s = self.service
        info = s.stats.summary()
        if self.external is not None:  # the status record reuses these percentiles instead of computing its own
            self.external.offer_loop_summary(dict(info))
        info.update({"state": s.supervisor.state.value, "telemetry_dropped": s.telemetry.dropped,
                     "telemetry_published": self.publisher.published,
                     "bus_drops": s.link.drops, "commands_rejected": self.validator.rejected,
                     "commands_rejected_by": dict(self.validator.rejected_by),
                     "gateway": self.gateway_stats()})
        if self.external is not None:
            info.update({"commands_rejected": self.external.rejected,
                         "commands_rejected_by": self.external.rejected_by, "gateway": self.external.stats()})
        return info

    def gateway_stats(self) -> dict[str, Any]:
        """Inputs the gateway handled, the longest one (µs wall and CPU), errors, gets waiting for the loop."""
        return {**self.cost.figures(), "pending": len(self._pending)}

    def _op(self, key: Any) -> str:
        return str(key).rsplit("/", 1)[-1]

    def _validate(self, op: str, payload: Any) -> Command | Rejection:
        return self.validator.validate_zbytes(op, payload, time.monotonic())

    def _on_put(self, sample: Any) -> None:
        """Every put is answered on cmd/reply: accepted ones by the loop, refused ones here."""
        op = short_op(self._op(sample.key_expr))
        if op == "reply":
            return
        out = self._validate(op, sample.payload)
        try:
            if isinstance(out, Rejection):
                self.service.replies.put(reply_payload(op, False, out.reason, out.id,
                                                       self.service.supervisor.state.value))
                self.service.telemetry.wake()  # the publisher thread waits on the state queue
                return
            self.service.submit(out)
        except Exception as exc:  # noqa: BLE001
            log.warning("command %s failed: %s", op, exc)

    def _on_query(self, query: Any, now: float | None = None) -> None:
        """Every get is answered: a refusal at once; an accepted command with the loop's verdict once its slot
        is filled (:meth:`_answer_pending`), or with a time-out refusal; an internal error as a refusal."""
        op = short_op(self._op(query.key_expr))
        if op == "reply":
            return
        state = self.service.supervisor.state.value
        try:
            out = self._validate(op, query.payload)
            if isinstance(out, Rejection):
                body = reply_payload(op, False, out.reason, out.id, state)
            else:
                slot = ReplySlot()
                self.service.submit(out, slot)
                t = time.monotonic() if now is None else now
                self._pending.append((query, op, out, slot, t + QUERY_WAIT_S))
                return
        except Exception as exc:  # noqa: BLE001
            self.validator.count_rejection("internal")
            body = reply_payload(op, False, f"command failed ({type(exc).__name__})", None, state)
        self._reply(query, query.key_expr, body)

    def _answer_pending(self, now: float) -> None:
        """Answer the queries whose command the loop has applied, or that waited :data:`QUERY_WAIT_S`."""
        keep = []
        for item in self._pending:
            query, op, cmd, slot, deadline = item
            if slot.event.is_set():
                body = reply_payload(op, slot.ok, slot.reason, cmd.id, slot.state)
            elif now >= deadline and slot.claim.acquire(blocking=False):  # the loop will now skip it
                why = ("the service is stopping" if now == math.inf else
                       "the loop did not apply the command in time (is it running?); it will not be applied")
                body = reply_payload(op, False, why, cmd.id, self.service.supervisor.state.value)
            elif now == math.inf:  # stopping while the loop is applying it right now
                body = reply_payload(op, False, "the service stopped while applying the command", cmd.id,
                                     self.service.supervisor.state.value)
            else:
                keep.append(item)
                continue
            self._reply(query, query.key_expr, body)
        self._pending = keep

    def _reply(self, query: Any, key: Any, body: bytes) -> None:
        try:
            query.reply(key, body, encoding=self._json)
        except Exception as exc:  # noqa: BLE001 - the querier may be gone; the gateway goes on
            self.cost.errors += 1
            log.debug("query reply failed: %s", exc)

    def _serve(self) -> None:
        """The gateway thread: drain the channels, validate, submit, answer; sleep :data:`POLL_S`."""
        from controller.service.rt import set_fifo

        if self._gateway_prio > 0:
            ok, why = set_fifo(self._gateway_prio)
            if not ok:
                log.info("command gateway thread: %s", why)
        handlers = ((self._sub, self._on_put, "put"), (self._cmd_q, self._on_query, "get"),
                    (self._status_q, self._on_status, "status"))
        while not self._stop.is_set():
            drain(handlers, self.cost, self._stop.is_set)
            if self._pending:
                self._answer_pending(time.monotonic())
            self._stop.wait(POLL_S)
        if self._pending:  # answered, never dropped
            self._answer_pending(math.inf)

    def _on_status(self, query: Any) -> None:
        try:
            st = self.service.status()
            st["gateway"] = self.gateway_stats()
            body = json.dumps(st).encode()
        except Exception as exc:  # noqa: BLE001 - a status query is always answered
            log.warning("status failed: %s", exc)
            body = json.dumps({"v": 1, "error": f"status unavailable ({type(exc).__name__})"}).encode()
        self._reply(query, self.keys["status"], body)

    def close(self) -> None:
        self._stop.set()
        if self._gateway.is_alive() and self._gateway is not threading.current_thread():
            self._gateway.join(timeout=2.0)
        self.publisher.stop()
        for ent in (self._sub, self._cmd_q, self._status_q, self._token):
            if ent is None:
                continue
            with contextlib.suppress(Exception):  # closing twice or after the session is fine
                ent.undeclare()
