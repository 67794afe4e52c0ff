"""The command gateway in its own process (issue 14): commands and status queries are parsed and validated in
a spawned process; the loop's process receives only fixed-size validated records, answers verdicts and writes
the status record; a dead gateway process is seen, reported and restarted while the loop runs on.

The records themselves are checked here too: every command the validator accepts survives the round trip, and
no byte string makes the loop's side do anything but apply a valid command or refuse the record."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from waiting import wait_for as _wait

from controller.config import dump_config, load_config
from controller.service.auth import make_credentials
from controller.service.commands import Command, CommandValidator
from controller.service.gateway_child import policy_names
from controller.service.gateway_wire import (
    _CMD,
    MAX_MESSAGE,
    GatewayShm,
    RecordError,
    decode_command,
    decode_verdict,
    encode_command,
    encode_verdict,
)

ROOT = Path(__file__).resolve().parents[1]
CFG = load_config()
POLICIES = policy_names(CFG)
LIMITS = np.asarray(CFG.robot.joint_limit_rad, dtype=float)


# ---------------------------------------------------------------------- records


@pytest.mark.parametrize("payload", ['{"q": [0.1, -0.2, 0.3], "id": "a-é"}', '{"policy": "constant", "pct": 40}',
                                     '{"policy": "max", "id": 9007199254740992}', '{}', '{"id": -7}'])
@pytest.mark.parametrize("op", ["move", "stiffness", "stop", "reset", "release", "resume"])
def test_every_accepted_command_survives_the_record(op: str, payload: str) -> None:
    v = CommandValidator(LIMITS, set(POLICIES), rate_hz=1e6, burst=1000)
    cmd = v.validate(op, payload.encode(), 0.0)
    if not isinstance(cmd, Command):
        return  # refused by the validator: never becomes a record
    rec = encode_command(cmd, 42, POLICIES)
    assert len(rec) == _CMD.size <= MAX_MESSAGE
    token, back = decode_command(rec, POLICIES, LIMITS)
    assert token == 42 and back.op == cmd.op and back.id == cmd.id
    assert set(back.args) == set(cmd.args)
    for k, x in cmd.args.items():
        assert np.allclose(back.args[k], x) if k == "q" else back.args[k] == x


def test_records_the_loop_side_must_not_apply_are_refused() -> None:
    good = encode_command(Command("move", {"q": np.array([0.1, 0.2, 0.3])}), 1, POLICIES)
    assert decode_command(good, POLICIES, LIMITS)[1].op == "move"
    outside = encode_command(Command("move", {"q": np.array([0.1, 0.2, LIMITS[2] + 0.5])}), 1, POLICIES)
    nan = encode_command(Command("move", {"q": np.array([0.1, np.nan, 0.0])}), 1, POLICIES)
    short = encode_command(Command("move", {"q": np.array([0.1, 0.2])}), 1, POLICIES)
    for bad in (outside, nan, short, good[:-1], good + b"\0", b"", b"X" + good[1:]):
        with pytest.raises(RecordError):
            decode_command(bad, POLICIES, LIMITS)


@settings(max_examples=300, deadline=None, database=None)
@given(st.binary(min_size=0, max_size=_CMD.size + 8))
def test_no_byte_string_is_anything_but_a_valid_command_or_a_refusal(data: bytes) -> None:
    if len(data) == _CMD.size:
        data = b"C" + data[1:]
    try:
        _, cmd = decode_command(data, POLICIES, LIMITS)
    except RecordError:
        return
    v = CommandValidator(LIMITS, set(POLICIES), rate_hz=1e6, burst=1000)
    assert cmd.op in POLICIES or cmd.op in ("move", "stiffness", "stop", "reset", "release", "resume")
    if cmd.op == "move":
        assert np.all(np.isfinite(cmd.args["q"])) and np.all(np.abs(cmd.args["q"]) <= LIMITS)
    payload = json.dumps({k: (list(x) if k == "q" else x) for k, x in cmd.args.items()} |
                         ({"id": cmd.id} if cmd.id is not None else {}))
    assert isinstance(v.validate(cmd.op, payload.encode(), 0.0), Command)  # what the validator itself accepts


def test_verdicts_are_bounded_and_round_trip() -> None:
    rec = encode_verdict(7, True, "running", "x" * 5000)
    token, ok, state, reason = decode_verdict(rec)
    assert (token, ok, state) == (7, True, "running") and 0 < len(reason.encode()) <= 240
    assert len(rec) <= MAX_MESSAGE


def test_shared_blobs_round_trip_and_refuse_oversize() -> None:
    shm = GatewayShm.create()
    try:
        other = GatewayShm.attach(shm.name)
        shm.status.write(b'{"v": 1}', tag=5)
        assert other.status.read() == (5, b'{"v": 1}')
        other.stats.write(json.dumps({"rejected": 3}).encode())
        assert shm.read_stats() == {"rejected": 3}
        with pytest.raises(ValueError):
            shm.state.write(b"x" * 1000)
        other.close()
    finally:
        shm.close()


# ---------------------------------------------------------------------- the running controller


@pytest.fixture
def controller(tmp_path: Path) -> Any:
    """``softarm controller`` (no boards: it waits for them) with per-run identities, listening on loopback."""
    from drivers.zenoh_session import free_tcp_port, open_session

    creds = make_credentials(tmp_path / "zenoh")
    pw = dict(ln.split(":") for ln in creds.dictionary_file.read_text().split())
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg = replace(CFG, zenoh=replace(CFG.zenoh, listen=(ep,), connect=(), config_file=str(creds.controller_file)),
                  flight_recorder=replace(CFG.flight_recorder, enabled=False),
                  perception=replace(CFG.perception, enabled=False))  # not what is tested here; it costs a core
    assert cfg.zenoh.gateway == "process"  # the default
    conf = tmp_path / "ctl.yaml"
    conf.write_text(dump_config(cfg))
    err = open(tmp_path / "ctl.err", "wb")  # noqa: SIM115
    proc = subprocess.Popen([sys.executable, "-m", "softarm", "controller", "--config", str(conf), "--duration", "60",
                             "--status-json", str(tmp_path / "status.json")], cwd=ROOT, stdout=err, stderr=err)
    sessions: list[Any] = []

    def peer(user: str | None) -> Any:
        extra = {} if user is None else {"transport/auth/usrpwd/user": user, "transport/auth/usrpwd/password": pw[user]}
        s = open_session(connect=[ep], extra=extra)
        sessions.append(s)
        return s

    try:
        yield proc, peer, cfg, tmp_path
    finally:
        for s in sessions:
            s.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        err.close()


def _get(s: Any, key: str, payload: bytes = b"{}", timeout: float = 3.0) -> list[dict[str, Any]]:
    return [json.loads(r.ok.payload.to_bytes()) for r in s.get(key, payload=payload, timeout=timeout)
            if r.ok is not None]


@pytest.mark.realtime
def test_commands_and_status_are_served_by_the_gateway_process_and_it_is_restarted(controller: Any) -> None:
    proc, peer, cfg, tmp = controller
    key = f"softarm/{cfg.zenoh.robot}"
    op = peer("operator")
    replies: list[dict[str, Any]] = []
    op.declare_subscriber(f"{key}/cmd/reply", lambda s: replies.append(json.loads(s.payload.to_bytes())))
    assert _wait(lambda: bool(_get(op, f"{key}/status", timeout=1.0)), 90), (tmp / "ctl.err").read_text()[-3000:]
    st = _get(op, f"{key}/status")[0]
    gw = st["gateway"]
    assert gw["isolation"] == "process" and gw["process_alive"] and gw["pid"] not in (proc.pid, os.getpid())
    # a get is validated there and applied by the loop: its verdict comes back
    r = _get(op, f"{key}/cmd/stop", b'{"id": "s1"}')
    assert len(r) == 1 and r[0]["id"] == "s1" and r[0]["op"] == "stop" and isinstance(r[0]["ok"], bool)
    # refusals: answered (get) or published (put), counted by kind
    r = _get(op, f"{key}/cmd/move", ('{"q": [' + "9" * 400 + ', 0, 0]}').encode())
    assert len(r) == 1 and not r[0]["ok"] and "number" in r[0]["reason"]
    op.put(f"{key}/cmd/move", b"x" * (1 << 20))
    assert _wait(lambda: any(not x["ok"] and "at most" in x["reason"] for x in replies), 5), replies
    assert _wait(lambda: {"number", "too_large"} <= set(_get(op, f"{key}/status")[0]["commands_rejected_by"]), 5)
    # an anonymous peer gets nothing at all (zenoh refuses its session, or it is answered nothing)
    try:
        anon = peer(None)
    except Exception:  # noqa: BLE001 - zenoh's own error
        anon = None
    if anon is not None:
        assert not _get(anon, f"{key}/status", timeout=1.0)
        assert not _get(anon, f"{key}/cmd/stop", timeout=1.0)
    # the gateway process dies: detected, reported, restarted; the loop's process runs on
    cycles0 = st["loop"]["cycles"]
    os.kill(gw["pid"], signal.SIGKILL)
    def restarted() -> bool:
        s = _get(op, f"{key}/status", timeout=1.0)
        return bool(s) and s[0]["gateway"]["restarts"] >= 1

    assert _wait(restarted, 60), (tmp / "ctl.err").read_text()[-3000:]
    st2 = _get(op, f"{key}/status")[0]
    assert st2["gateway"]["pid"] != gw["pid"] and st2["gateway"]["deaths"] == 1 and proc.poll() is None
    assert st2["loop"]["cycles"] > cycles0
    r = _get(op, f"{key}/cmd/reset", b'{"id": 3}')
    assert len(r) == 1 and r[0]["id"] == 3
    assert "command gateway process gone" in (tmp / "ctl.err").read_text()


def test_every_query_is_answered_even_when_the_loops_process_does_not_answer() -> None:
    """The gateway process alone (its pipe's other end never answers): a valid get is answered after the
    backstop, a status query after its wait, a refused put is published, and refusals are counted by kind."""
    import multiprocessing as mp
    import threading

    from controller.service.gateway_child import BACKSTOP_S, GatewayServer
    from controller.service.gateway_wire import decode_command, encode_verdict
    from drivers.zenoh_session import free_tcp_port, open_session

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    ctl = open_session(listen=[ep], connect=[])
    cli = open_session(connect=[ep])
    mine, theirs = mp.Pipe(duplex=True)
    shm = GatewayShm.create()
    server = GatewayServer(CFG, ctl, theirs, shm)
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            server.serve_once(0.002)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    key = f"softarm/{CFG.zenoh.robot}"
    replies: list[dict[str, Any]] = []
    cli.declare_subscriber(f"{key}/cmd/reply", lambda s: replies.append(json.loads(s.payload.to_bytes())))
    try:
        time.sleep(0.5)
        t0 = time.monotonic()
        r = _get(cli, f"{key}/cmd/stop", b'{"id": 5}', timeout=BACKSTOP_S + 3)
        assert len(r) == 1 and not r[0]["ok"] and r[0]["id"] == 5 and "did not answer" in r[0]["reason"]
        assert time.monotonic() - t0 >= BACKSTOP_S - 0.1
        assert mine.poll(0) and decode_command(mine.recv_bytes(), POLICIES, LIMITS)[1].op == "stop"
        s = _get(cli, f"{key}/status", timeout=3.0)
        assert len(s) == 1 and "error" in s[0]
        cli.put(f"{key}/cmd/move", b'{"q": [NaN, 0, 0]}')
        assert _wait(lambda: any("finite" in x["reason"] for x in replies), 3.0), replies
        # a verdict that does arrive is the answer
        while mine.poll(0):
            mine.recv_bytes()  # the status request
        got: list[list[dict[str, Any]]] = []
        q = threading.Thread(target=lambda: got.append(_get(cli, f"{key}/cmd/reset", b'{"id": "r"}')))
        q.start()
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            if not mine.poll(0.05):
                continue
            msg = mine.recv_bytes()
            if msg[:1] == b"C":
                token, cmd = decode_command(msg, POLICIES, LIMITS)
                assert cmd.op == "reset" and cmd.id == "r"
                mine.send_bytes(encode_verdict(token, True, "ready", "reset"))
                break
        q.join(5.0)
        assert got and got[0] and got[0][0]["ok"] and got[0][0]["state"] == "ready" and got[0][0]["id"] == "r"
        server.write_stats()
        assert shm.read_stats()["rejected_by"].get("number", 0) >= 1
    finally:
        stop.set()
        th.join(2.0)
        server.close()
        cli.close()
        ctl.close()
        shm.close()
