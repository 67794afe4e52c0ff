"""Zenoh access control on the command keys with the shipped config (config/zenoh/controller-acl.json5).

Real sessions on loopback: a listener standing in for the controller (the service's key layout from
``controller.service.telemetry.keys``: telemetry publisher, cmd/* subscriber and queryable, status queryable,
liveliness token, depth subscriber) and peers logging in as operator, viewer, camera, with a wrong
password, and with none.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from waiting import wait_for

from controller.service.telemetry import keys
from drivers.zenoh_session import free_tcp_port, open_session

ROOT = Path(__file__).resolve().parents[1]
CONTROLLER_CFG = ROOT / "config" / "zenoh" / "controller-acl.json5"
ROBOT = "arm1"
K = keys(ROBOT)
DEPTH = f"softarm/{ROBOT}/camera/cam0/depth"
PASSWORDS = {"operator": "op-secret", "viewer": "view-secret", "camera": "cam-secret"}


def _wait(cond: Callable[[], bool], timeout: float = 5.0) -> bool:
    return wait_for(cond, timeout, poll_s=0.02)


class Controller:
    def __init__(self, tmp_path: Path) -> None:
        users = tmp_path / "zenoh-users.txt"
        users.write_text("".join(f"{u}:{p}\n" for u, p in PASSWORDS.items()))
        users.chmod(0o600)
        self.ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.session = open_session(listen=[self.ep], connect=[], config_file=CONTROLLER_CFG,
                                    extra={"transport/auth/usrpwd/dictionary_file": str(users)})
        self.commands: list[tuple[str, bytes]] = []
        self.queries: list[bytes] = []
        self.depth: list[bytes] = []
        s = self.session
        self.ents: list[Any] = [
            s.declare_subscriber(f"{K['cmd']}/*", lambda x: self.commands.append(
                (str(x.key_expr), x.payload.to_bytes()))),
            s.declare_queryable(f"{K['cmd']}/*", self._on_cmd_query),
            s.declare_queryable(K["status"], lambda q: q.reply(K["status"], b'{"v":1,"state":"ready"}')),
            s.declare_subscriber(DEPTH, lambda x: self.depth.append(x.payload.to_bytes())),
            s.liveliness().declare_token(K["alive"]),
        ]
        self.pub = s.declare_publisher(K["state"])

    def _on_cmd_query(self, q: Any) -> None:
        self.queries.append(q.payload.to_bytes() if q.payload is not None else b"")
        q.reply(q.key_expr, b'{"v":1,"ok":true}')

    def close(self) -> None:
        self.session.close()


class Peer:
    def __init__(self, ep: str, user: str | None, password: str | None) -> None:
        extra: dict[str, Any] = {}
        cfg: Path | None = None
        if user is not None:
            shipped = ROOT / "config" / "zenoh" / f"peer-{user}.json5"  # the example, password overridden
            cfg = shipped if shipped.exists() else None
            extra = {"transport/auth/usrpwd/user": user, "transport/auth/usrpwd/password": password}
        self.session = open_session(connect=[ep], config_file=cfg, extra=extra)
        self.telemetry: list[bytes] = []
        self.sub = self.session.declare_subscriber(f"softarm/{ROBOT}/telemetry/**",
                                                   lambda x: self.telemetry.append(x.payload.to_bytes()))

    def connected(self) -> bool:
        return len(list(self.session.info.peers_zid())) > 0

    def get(self, key: str, payload: bytes = b"{}", timeout: float = 2.0) -> list[bytes]:
        out = []
        for r in self.session.get(key, payload=payload, timeout=timeout):
            if r.ok is not None:
                out.append(r.ok.payload.to_bytes())
        return out

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[Controller, dict[str, Peer]]]:
    ctl = Controller(tmp_path)
    peers = {"operator": Peer(ctl.ep, "operator", PASSWORDS["operator"]),
             "viewer": Peer(ctl.ep, "viewer", PASSWORDS["viewer"]),
             "camera": Peer(ctl.ep, "camera", PASSWORDS["camera"]),
             "intruder": Peer(ctl.ep, "operator", "guessed-wrong"),
             "anonymous": Peer(ctl.ep, None, None)}
    try:
        assert _wait(lambda: all(peers[n].connected() for n in ("operator", "viewer", "camera")))
        time.sleep(0.5)  # declarations travel after the session is up
        yield ctl, peers
    finally:
        for p in peers.values():
            p.close()
        ctl.close()


def test_only_operators_command_while_telemetry_reaches_everyone(rig: tuple[Controller, dict[str, Peer]]) -> None:
    ctl, peers = rig
    for name in ("viewer", "camera", "intruder", "anonymous"):
        peers[name].session.put(f"{K['cmd']}/stop", f'{{"id":"{name}"}}'.encode())
    peers["operator"].session.put(f"{K['cmd']}/stop", b'{"id":"operator"}')
    assert _wait(lambda: len(ctl.commands) >= 1)
    for i in range(20):
        ctl.pub.put(f'{{"v":1,"seq":{i}}}'.encode())
        time.sleep(0.01)
    assert _wait(lambda: all(len(peers[n].telemetry) == 20 for n in ("operator", "viewer", "camera")))
    time.sleep(0.3)  # a refused command would have arrived by now
    assert ctl.commands == [(f"{K['cmd']}/stop", b'{"id":"operator"}')]
    # wrong or missing credentials: no session at all, so nothing flows either way
    for name in ("intruder", "anonymous"):
        assert not peers[name].connected()
        assert peers[name].telemetry == []


def test_command_queries_are_operator_only_and_status_is_for_everyone(
        rig: tuple[Controller, dict[str, Peer]]) -> None:
    ctl, peers = rig
    assert peers["viewer"].get(f"{K['cmd']}/move", b'{"q":[0,0,0],"id":"viewer"}') == []
    assert peers["operator"].get(f"{K['cmd']}/move", b'{"q":[0,0,0],"id":"op"}') == [b'{"v":1,"ok":true}']
    assert ctl.queries == [b'{"q":[0,0,0],"id":"op"}']
    for name in ("operator", "viewer", "camera"):
        assert peers[name].get(K["status"]) == [b'{"v":1,"state":"ready"}']
    assert peers["intruder"].get(K["status"], timeout=0.5) == []
    alive = [str(r.ok.key_expr) for r in peers["viewer"].session.liveliness().get(K["alive"], timeout=2.0)
             if r.ok is not None]
    assert alive == [K["alive"]]


def test_only_the_camera_identity_may_publish_depth(rig: tuple[Controller, dict[str, Peer]]) -> None:
    ctl, peers = rig
    peers["viewer"].session.put(DEPTH, b"forged frame")
    peers["operator"].session.put(DEPTH, b"forged frame")
    peers["camera"].session.put(DEPTH, b"real frame")
    assert _wait(lambda: len(ctl.depth) >= 1)
    time.sleep(0.3)
    assert ctl.depth == [b"real frame"]


def test_a_viewer_recorder_records_telemetry_and_liveliness(rig: tuple[Controller, dict[str, Peer]],
                                                           tmp_path: Path) -> None:
    """softarm record with viewer credentials: its wide softarm/<robot>/** subscription is allowed."""
    from softarm.clients.recorder import McapRecorder, ZenohCapture, read_messages

    ctl, peers = rig
    rec = McapRecorder(tmp_path / "viewer.mcap")
    cap = ZenohCapture(peers["viewer"].session, ROBOT, rec)
    time.sleep(0.5)
    for i in range(10):
        ctl.pub.put(f'{{"v":1,"seq":{i}}}'.encode())
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and rec.counts[K["state"]] < 10:
        cap.pump(0.1)
    cap.close()
    rec.close()
    topics = [t for t, _, _ in read_messages(tmp_path / "viewer.mcap")]
    assert topics.count(K["state"]) == 10 and K["alive"] in topics
