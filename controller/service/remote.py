"""The service's Zenoh face: telemetry publisher, command subscriber/queryable, status queryable, liveliness.

Keys under ``softarm/<robot>/`` (payloads in docs/telemetry.md): ``telemetry/state``, ``telemetry/loop``
(published by :class:`~controller.service.telemetry.TelemetryPublisher` from its own thread), ``status``
(queryable: the service's status as JSON), ``alive`` (liveliness token), ``cmd/<op>`` (a ``put`` is
answered on ``cmd/reply``; a ``get`` with the command as payload is answered in the query reply, after
the loop has applied it). Every callback here runs on a Zenoh thread, never on the loop's.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from typing import Any

from controller.config.cforce import StiffnessConfig
from controller.service.commands import MAX_PAYLOAD_BYTES, Command, CommandValidator, Rejection, reply_payload, short_op
from controller.service.service import ControllerService, ReplySlot
from controller.service.telemetry import TelemetryPublisher, keys

log = logging.getLogger(__name__)
QUERY_WAIT_S = 1.0  # how long a command query waits for the loop to apply the command


def stiffness_policy_names() -> set[str]:
    import dataclasses

    f = {x.name: x for x in dataclasses.fields(StiffnessConfig)}["policy"]
    return set(f.metadata["choices"])


class RemoteInterface:
    def __init__(self, service: ControllerService, session: Any, *, robot: str | None = None,
                 loop_period_s: float = 1.0, validator: CommandValidator | None = None,
                 publisher_rt_priority: int = 0) -> None:
        import zenoh

        self.service = service
        self.session = session
        robot = robot or service.cfg.zenoh.robot
        self.keys = keys(robot)
        self.validator = validator or CommandValidator(service.arm.limits, stiffness_policy_names())
        self.publisher = TelemetryPublisher(session, robot, service.telemetry, self._loop_info, loop_period_s,
                                            replies=service.replies, rt_priority=publisher_rt_priority)
        cmd_keys = f"{self.keys['cmd']}/*"
        self._sub = session.declare_subscriber(cmd_keys, self._on_put)
        self._cmd_q = session.declare_queryable(cmd_keys, self._on_query)
        self._status_q = session.declare_queryable(self.keys["status"], self._on_status)
        self._token = session.liveliness().declare_token(self.keys["alive"])
        self._json = zenoh.Encoding.APPLICATION_JSON
        self.publisher.start()

    def _loop_info(self) -> dict[str, Any]:
        s = self.service
        info = s.stats.summary()
        info.update({"state": s.supervisor.state.value, "telemetry_dropped": s.telemetry.dropped,
                     "telemetry_published": self.publisher.published,
                     "bus_drops": s.link.drops, "commands_rejected": self.validator.rejected,
                     "commands_rejected_by": dict(self.validator.rejected_by)})
        return info

    def _op(self, key: Any) -> str:
        return str(key).rsplit("/", 1)[-1]

    def _validate(self, op: str, payload: Any) -> Command | Rejection:
        """The payload's length is checked on the ZBytes before it is copied into Python (a 1 MB put costs
        nothing but its transport); then the bounded validator. Never raises."""
        try:
            n = len(payload) if payload is not None else 0
            if n > MAX_PAYLOAD_BYTES:
                self.validator.count_rejection("too_large")
                return Rejection(op, f"payload of {n} bytes: at most {MAX_PAYLOAD_BYTES}", None, "too_large")
            return self.validator.validate(op, payload.to_bytes() if payload is not None else b"", time.monotonic())
        except Exception as exc:  # noqa: BLE001 - a bad command must never kill the Zenoh thread
            self.validator.count_rejection("internal")
            return Rejection(op, f"command could not be read ({type(exc).__name__})", None, "internal")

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

    def _on_query(self, query: Any) -> None:
        """Every get is answered: with the loop's verdict, a refusal, or an internal-error refusal."""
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
                if slot.event.wait(QUERY_WAIT_S):
                    body = reply_payload(op, slot.ok, slot.reason, out.id, slot.state)
                else:
                    body = reply_payload(op, False, "the loop did not apply the command in time (is it running?)",
                                         out.id, state)
        except Exception as exc:  # noqa: BLE001
            self.validator.count_rejection("internal")
            body = reply_payload(op, False, f"command failed ({type(exc).__name__})", None, state)
        query.reply(query.key_expr, body, encoding=self._json)

    def _on_status(self, query: Any) -> None:
        try:
            body = json.dumps(self.service.status()).encode()
        except Exception as exc:  # noqa: BLE001 - a status query is always answered
            log.warning("status failed: %s", exc)
            body = json.dumps({"v": 1, "error": f"status unavailable ({type(exc).__name__})"}).encode()
        query.reply(self.keys["status"], body, encoding=self._json)

    def close(self) -> None:
        self.publisher.stop()
        for ent in (self._sub, self._cmd_q, self._status_q, self._token):
            with contextlib.suppress(Exception):  # closing twice or after the session is fine
                ent.undeclare()
