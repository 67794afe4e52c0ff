"""Secure by default (issue 14): the controller refuses to open Zenoh unless its peers authenticate and an
ACL holds, the development switch is loud and refused on a real bus, and — with the per-run identities the
demo and the loop benchmark use — an anonymous peer can neither command, read, nor inject depth frames,
while operator, viewer and camera can do exactly their role (docs/security.md)."""

from __future__ import annotations

import json
import logging
import stat
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from waiting import wait_for

from controller.config import ConfigError, load_config
from controller.service.auth import controller_acl, inspect_zenoh_file, make_credentials, require_secure

ROOT = Path(__file__).resolve().parents[1]


def _wait(cond: Callable[[], bool], timeout: float = 5.0) -> bool:
    return wait_for(cond, timeout, poll_s=0.02)


def test_default_configuration_refuses_unauthenticated_zenoh() -> None:
    with pytest.raises(ConfigError, match="refusing to open Zenoh"):
        require_secure(load_config())


def test_controller_command_refuses_to_start_without_authentication(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "softarm", "controller", "--duration", "1"], capture_output=True,
                          text=True, timeout=60, cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "refusing to open Zenoh" in proc.stderr and "Traceback" not in proc.stderr


def test_development_switch_is_loud_and_refused_on_a_real_bus(caplog: pytest.LogCaptureFixture) -> None:
    cfg = load_config()
    dev = replace(cfg, zenoh=replace(cfg.zenoh, allow_unauthenticated=True))
    with caplog.at_level(logging.WARNING):
        assert require_secure(dev).startswith("UNAUTHENTICATED")
    assert any("UNAUTHENTICATED ZENOH" in r.getMessage() for r in caplog.records)
    real = replace(dev, bus=replace(dev.bus, interface="socketcan", channel="can0"))
    with pytest.raises(ConfigError, match="refused on a real CAN bus"):
        require_secure(real)
    vcan = replace(dev, bus=replace(dev.bus, interface="socketcan", channel="vcan0"))
    assert require_secure(vcan).startswith("UNAUTHENTICATED")


def test_a_config_without_acl_or_identities_is_refused(tmp_path: Path) -> None:
    cfg = load_config()
    only_auth = tmp_path / "auth-only.json5"
    only_auth.write_text('{transport: {auth: {usrpwd: {dictionary_file: "/x"}}}}')
    assert "access_control" in inspect_zenoh_file(str(only_auth)).problem
    none = tmp_path / "none.json5"
    none.write_text("{}")
    for f in (only_auth, none, tmp_path / "missing.json5"):
        with pytest.raises(ConfigError):
            require_secure(replace(cfg, zenoh=replace(cfg.zenoh, config_file=str(f))))
    shipped = ROOT / "config" / "zenoh" / "controller-acl.json5"
    assert inspect_zenoh_file(str(shipped)).problem == ""


def test_credentials_are_private_and_the_acl_is_the_shipped_one(tmp_path: Path) -> None:
    import zenoh

    creds = make_credentials(tmp_path / "c")
    assert stat.S_IMODE(creds.directory.stat().st_mode) == 0o700
    for f in (creds.dictionary_file, creds.controller_file, creds.listener_file, *creds.peer_files.values()):
        assert stat.S_IMODE(f.stat().st_mode) == 0o600
    lines = creds.dictionary_file.read_text().split()
    assert {ln.split(":")[0] for ln in lines} == {"operator", "viewer", "camera"}
    assert len({ln.split(":")[1] for ln in lines}) == 3 and all(len(ln.split(":")[1]) == 32 for ln in lines)
    assert make_credentials(tmp_path / "d").dictionary_file.read_text() != creds.dictionary_file.read_text()
    cfg = load_config()
    assert require_secure(replace(cfg, zenoh=replace(cfg.zenoh, config_file=str(creds.controller_file)))) == \
        "authenticated peers, access control on"
    shipped = zenoh.Config.from_file(str(ROOT / "config" / "zenoh" / "controller-acl.json5"))
    ours = zenoh.Config()
    ours.insert_json5("access_control", json.dumps(controller_acl()))
    assert json.loads(ours.get_json("access_control")) == json.loads(shipped.get_json("access_control"))


def test_anonymous_peer_cannot_command_read_or_inject(tmp_path: Path) -> None:
    """The service's real Zenoh face (RemoteInterface) and perception subscriber on a session with this run's
    identities; peers: operator, viewer, camera, a wrong password, and none."""
    from perception_helpers import small_config

    from controller.perception.precompute import build_index, geometry_from_config
    from controller.perception.worker import PerceptionWorker
    from controller.service.remote import RemoteInterface
    from controller.service.service import ControllerService
    from drivers.camera.wire import DepthFrame, depth_key, encode_frame
    from drivers.can import open_bus
    from drivers.zenoh_session import free_tcp_port, open_session

    creds = make_credentials(tmp_path / "creds")
    cfg = small_config(grid=8, width=80, cache_dir=str(tmp_path))
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    ctl = open_session(listen=[ep], connect=[], config_file=creds.controller_file)
    bus = open_bus("virtual", f"secure-{time.monotonic_ns()}", 1_000_000)
    svc = ControllerService(cfg, bus)
    ri = RemoteInterface(svc, ctl)
    geom, cam = geometry_from_config(cfg)
    worker = PerceptionWorker(cfg, session=ctl, q_source=lambda: np.zeros(3), index=build_index(geom, cam))
    worker.start()
    pw = {ln.split(":")[0]: ln.split(":")[1] for ln in creds.dictionary_file.read_text().split()}

    def peer(user: str | None, password: str | None = None) -> Any:
        if user is None:
            return open_session(connect=[ep])
        return open_session(connect=[ep], extra={"transport/auth/usrpwd/user": user,
                                                 "transport/auth/usrpwd/password": password or pw[user]})

    peers = {"operator": peer("operator"), "viewer": peer("viewer"), "camera": peer("camera"),
             "intruder": peer("operator", "0" * 32), "anonymous": peer(None)}
    telemetry: dict[str, list[bytes]] = {n: [] for n in peers}
    subs = [s.declare_subscriber(f"softarm/{cfg.zenoh.robot}/telemetry/**",
                                 lambda x, n=n: telemetry[n].append(b"")) for n, s in peers.items()]
    try:
        assert _wait(lambda: all(len(list(peers[n].info.peers_zid())) > 0 for n in ("operator", "viewer", "camera")))
        assert not list(peers["anonymous"].info.peers_zid()) and not list(peers["intruder"].info.peers_zid())
        time.sleep(0.5)
        key = f"softarm/{cfg.zenoh.robot}"

        def get(n: str, k: str, payload: bytes = b"{}") -> list[bytes]:
            return [r.ok.payload.to_bytes() for r in peers[n].get(k, payload=payload, timeout=1.5) if r.ok is not None]

        W, H = cfg.camera.width, cfg.camera.height
        for seq, n in enumerate(("anonymous", "intruder", "viewer", "operator")):
            peers[n].put(f"{key}/cmd/stop", b'{"id": "%s"}' % n.encode())
            assert get(n, f"{key}/cmd/stop") == [] or n == "operator"
            assert get(n, f"{key}/status") == [] or n in ("viewer", "operator")
            peers[n].put(depth_key(cfg.zenoh.robot, cfg.camera.name), encode_frame(DepthFrame(
                cfg.camera.name, seq, time.time(), cfg.camera.depth_unit_m, np.full((H, W), 3000, np.uint16))))
        time.sleep(0.3)
        assert worker.received == 0  # no depth frame from anyone but the camera
        peers["camera"].put(depth_key(cfg.zenoh.robot, cfg.camera.name), encode_frame(DepthFrame(
            cfg.camera.name, 99, time.time(), cfg.camera.depth_unit_m, np.full((H, W), 3000, np.uint16))))
        assert _wait(lambda: worker.received == 1)
        # only the operator's commands reached the validator: its put and its get
        assert _wait(lambda: ri.validator.accepted + ri.validator.rejected == 2)
        for _ in range(3):
            svc._sample(0.0)  # telemetry samples out through the real publisher
        svc.telemetry.wake()
        assert _wait(lambda: all(telemetry[n] for n in ("operator", "viewer", "camera")))
        assert telemetry["anonymous"] == [] and telemetry["intruder"] == []
    finally:
        for s in subs:
            s.undeclare()
        for s in peers.values():
            s.close()
        worker.stop()
        ri.close()
        ctl.close()
        bus.shutdown()

