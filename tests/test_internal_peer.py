"""The perception process's per-run login: it joins an authenticated controller session with exactly the
rights perception needs (depth frames in, perception keys out), and the deployer's files are untouched."""

from __future__ import annotations

import json
import stat
import time
from pathlib import Path

import pytest

from controller.service.auth import make_credentials
from controller.service.internal_peer import InternalPeer, NoInternalLogin, internal_peer
from drivers.zenoh_session import free_tcp_port, open_session


def test_no_config_file_means_no_login_needed() -> None:
    peer = internal_peer("")
    assert peer.child_config_file is None and peer.session_extra == {}


def test_mutual_tls_has_no_per_run_login(tmp_path: Path) -> None:
    f = tmp_path / "tls.json5"
    f.write_text(json.dumps({"transport": {"link": {"tls": {"enable_mtls": True}}}}))
    with pytest.raises(NoInternalLogin):
        internal_peer(str(f))


def _receive(ctl_extra: dict, child_file: str | None, creds_cam: Path, ctl_file: Path) -> int:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    ctl = open_session(listen=[ep], connect=[], config_file=ctl_file, extra=ctl_extra)
    got: list[int] = []
    sessions = [ctl]
    try:
        child = open_session(mode="client", connect=[ep], config_file=child_file)
        sessions.append(child)
        cam = open_session(connect=[ep], config_file=creds_cam)
        sessions.append(cam)
        child.declare_subscriber("softarm/arm1/camera/cam0/depth", lambda s: got.append(1))
        time.sleep(1.0)
        for _ in range(5):
            cam.put("softarm/arm1/camera/cam0/depth", b"frame")
            time.sleep(0.05)
        time.sleep(0.5)
    finally:
        for s in reversed(sessions):
            s.close()
    return len(got)


def test_login_receives_depth_through_the_controllers_acl(tmp_path: Path) -> None:
    creds = make_credentials(tmp_path / "creds")
    before = creds.dictionary_file.read_text()
    peer: InternalPeer = internal_peer(str(creds.controller_file))
    try:
        assert peer.child_config_file is not None and peer.directory is not None
        assert stat.S_IMODE(peer.directory.stat().st_mode) == 0o700
        assert stat.S_IMODE(Path(peer.child_config_file).stat().st_mode) == 0o600
        assert creds.dictionary_file.read_text() == before  # the deployer's dictionary is never written
        assert _receive(peer.session_extra, peer.child_config_file, creds.peer_files["camera"],
                        creds.controller_file) == 5
    finally:
        peer.close()
    assert not peer.directory.exists()


def test_without_the_login_the_child_is_refused(tmp_path: Path) -> None:
    creds = make_credentials(tmp_path / "creds")
    with pytest.raises(Exception):  # noqa: B017 - zenoh's own error: the controller does not let it in
        _receive({}, None, creds.peer_files["camera"], creds.controller_file)
