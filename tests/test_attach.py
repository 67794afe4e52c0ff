"""Attaching to a running system: run files (drivers/zenoh_announce.py), how monitor/record pick their
endpoints and say why, ``--count`` counting what is shown, timeouts that explain themselves, and a
``softarm --help`` written for users."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from controller.config import load_config
from drivers.zenoh_announce import announce, discover, run_file, withdraw
from drivers.zenoh_session import free_tcp_port, open_session
from softarm.cli import COMMANDS, _command_parser, main, top_help
from softarm.clients.attach import resolve, silence_hint


def test_announce_discover_withdraw(tmp_path: Path) -> None:
    path = announce("armx", "demo", ["tcp/127.0.0.1:1234", "tcp/127.0.0.1:1235"], directory=tmp_path, out="o")
    announce("armx", "controller", ["tcp/127.0.0.1:1234"], directory=tmp_path)
    announce("other", "demo", ["tcp/127.0.0.1:9"], directory=tmp_path)
    found = discover("armx", tmp_path)
    assert len(found.live) == 2 and not found.skipped
    assert found.endpoints == ["tcp/127.0.0.1:1234", "tcp/127.0.0.1:1235"]  # the demo's: it names them all
    assert "softarm demo" in found.describe() and str(path) in found.describe()
    assert "1 other announcement(s)" in found.describe()
    withdraw(path, pid=os.getpid() + 1)  # not ours: stays
    assert path.exists()
    withdraw(path)
    assert not path.exists()


def test_the_newest_system_is_chosen_and_other_namespaces_ignored(tmp_path: Path) -> None:
    old = announce("armx", "demo", ["tcp/127.0.0.1:1"], directory=tmp_path)
    doc = json.loads(old.read_text())
    doc["started_unix"] -= 100
    old.write_text(json.dumps(doc))
    new = old.with_name("armx.demo2.json")
    doc.update(role="demo", endpoints=["tcp/127.0.0.1:2"], started_unix=doc["started_unix"] + 50)
    new.write_text(json.dumps(doc))
    assert discover("armx", tmp_path).endpoints == ["tcp/127.0.0.1:2"]  # never a merge of two systems
    doc.update(netns="net:[1]", started_unix=doc["started_unix"] + 100, endpoints=["tcp/127.0.0.1:3"])
    (tmp_path / "armx.ns.json").write_text(json.dumps(doc))
    found = discover("armx", tmp_path)
    assert found.endpoints == ["tcp/127.0.0.1:2"] and any("another network namespace" in s for s in found.skipped)


def test_stale_and_malformed_run_files_are_skipped(tmp_path: Path) -> None:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    announce("armx", "demo", ["tcp/127.0.0.1:1"], directory=tmp_path, pid=dead.pid)
    # a live pid whose start time differs: the pid was reused by another process
    p = announce("armx", "controller", ["tcp/127.0.0.1:2"], directory=tmp_path)
    doc = json.loads(p.read_text())
    doc["pid_start"] = "1"
    p.write_text(json.dumps(doc))
    (tmp_path / "armx.junk.json").write_text("{not json")
    (tmp_path / "armx.bad.json").write_text(json.dumps({"format": "softarm-run", "robot": "armx", "pid": 1,
                                                        "endpoints": ["no-slash"]}))
    found = discover("armx", tmp_path)
    assert found.live == [] and len(found.skipped) == 4
    assert sum(s.endswith("is not running)") for s in found.skipped) == 2


def test_resolve_order_and_reasons(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SOFTARM_RUN_DIR", str(tmp_path))
    cfg = load_config()
    att = resolve(None, None, cfg)
    assert att.endpoints == tuple(cfg.zenoh.connect) and "built-in zenoh.connect" in att.why
    announce(cfg.zenoh.robot, "demo", ["tcp/127.0.0.1:4711"], directory=tmp_path)
    att = resolve(None, None, cfg)
    assert att.endpoints == ("tcp/127.0.0.1:4711",) and "softarm demo" in att.why
    assert resolve(["tcp/127.0.0.1:1"], None, cfg).why == "from --connect"
    assert resolve(None, "my.yaml", cfg).why == "zenoh.connect of my.yaml"  # an explicit config wins


def test_silence_hint_tells_a_closed_port_from_a_quiet_one() -> None:
    import socket

    from softarm.clients.attach import Attach

    closed = f"tcp/127.0.0.1:{free_tcp_port()}"
    assert "nothing listens on " + closed in silence_hint(Attach((closed,), "x"), "arm1", 5)
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        ep = f"tcp/127.0.0.1:{srv.getsockname()[1]}"
        hint = silence_hint(Attach((ep,), "x"), "arm1", 5)
    assert "connected to " + ep in hint and "robot 'arm1'" in hint


@pytest.fixture()
def publisher() -> Iterator[str]:
    """A Zenoh peer listening on a free port that publishes telemetry/state at ~100 Hz (with a field this
    monitor does not know, and without some it does)."""
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    session = open_session(listen=[ep], connect=[])
    pub = session.declare_publisher("softarm/arm1/telemetry/state")
    stop = threading.Event()

    def run() -> None:
        seq = 0
        while not stop.is_set():
            doc: dict[str, Any] = {"v": 1, "seq": seq, "t": seq * 0.01, "state": "running", "q": [0.1, 0.2, 0.3],
                                   "f_r": [0.0, 0.5, 0.0], "separation_m": 0.25, "contact_events": 3}
            pub.put(json.dumps(doc).encode())
            seq += 1
            time.sleep(0.01)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    time.sleep(0.3)
    try:
        yield ep
    finally:
        stop.set()
        th.join(2)
        pub.undeclare()
        session.close()


def test_monitor_count_counts_views_shown(publisher: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["monitor", "--count", "3", "--connect", publisher, "--timeout", "20"]) == 0
    out, err = capsys.readouterr()
    views = out.split("softarm monitor — Ctrl-C to quit")
    with_data = [v for v in views if "q (rad)" in v]
    assert len(with_data) == 3  # three updates shown, not three messages taken in before the first draw
    assert "contact_events 3" in with_data[-1]  # a field this monitor does not know is shown, not dropped
    assert "separation 0.250 m" in with_data[-1] and "separation_m" not in with_data[-1]  # known: shown once
    assert "STATE RUNNING" in with_data[-1].upper()
    assert f"connecting to {publisher} (from --connect)" in err


def test_monitor_finds_an_announced_system(publisher: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("SOFTARM_RUN_DIR", str(tmp_path))
    path = announce("arm1", "demo", [publisher], directory=tmp_path)
    assert main(["monitor", "--json", "--count", "5", "--timeout", "20"]) == 0
    out, err = capsys.readouterr()
    lines = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
    assert len(lines) == 5 and all(d["key"] == "softarm/arm1/telemetry/state" for d in lines)
    assert f"connecting to {publisher}" in err and str(path) in err


def test_monitor_timeout_says_why(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("SOFTARM_RUN_DIR", str(tmp_path))
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    assert main(["monitor", "--connect", ep, "--timeout", "1"]) == 1
    err = capsys.readouterr().err
    assert f"connecting to {ep}" in err and "--timeout 1 s" in err and f"nothing listens on {ep}" in err


def test_record_without_anything_to_record_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "empty.mcap"
    assert main(["record", "--out", str(out), "--connect", ep, "--duration", "1"]) == 1
    text = capsys.readouterr().out
    assert f"connecting to {ep} (from --connect)" in text and "holds no messages" in text and out.exists()


def test_run_file_lives_in_the_run_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SOFTARM_RUN_DIR", str(tmp_path / "r"))
    p = announce("arm1", "controller", ["tcp/127.0.0.1:7447"])
    assert p == run_file("arm1", "controller") and p.parent == tmp_path / "r"
    withdraw(p)


# ------------------------------------------------------------------ help written for users

def test_every_option_of_every_command_has_help() -> None:
    missing = []
    for words, (module, helptext) in COMMANDS.items():
        try:
            parser, _ = _command_parser(words, module, helptext)
        except ModuleNotFoundError as exc:  # an optional extra's command still needs its help
            pytest.fail(f"softarm {words}: {exc}")
        for a in parser._actions:
            if a.help == "==SUPPRESS==":  # internal worker flags of bench loop, deliberately hidden
                continue
            if not a.help or not a.help.strip():
                missing.append(f"softarm {words} {'/'.join(a.option_strings) or a.dest}")
    assert missing == []


def test_top_help_is_for_users(capsys: pytest.CaptureFixture[str]) -> None:
    text = top_help()
    assert "registry" not in text and "subcommand" not in text
    assert "softarm demo --out demo-out" in text
    for words, (_, helptext) in COMMANDS.items():
        assert words in text and helptext.split()[0] in text
    assert main(["--help"]) == 0 and "watch a running system:" in capsys.readouterr().out
    assert main(["nonsense"]) == 2 and "softarm --help" in capsys.readouterr().err
    assert main(["sim", "--help"]) == 0 and "canhub" in capsys.readouterr().out
