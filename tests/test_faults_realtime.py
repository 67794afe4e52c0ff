"""Faults and fuzzing in the real-time, multi-process setup (issue 7 items 3 and 6; docs/faults.md).

One rig for the whole module, inside a network namespace the test creates and deletes (DESIGN.md §10):
``softarm sim plant`` (boards + pymunk plant on udp_multicast, fault channel on Zenoh), ``softarm controller``
(perception enabled), ``softarm camera`` (a file source of empty frames, so vision is fresh and the C-Force
has nothing to push against) and tests/faults_probe.py (a Zenoh peer the test drives over stdin/stdout:
fault injection, commands, garbage, telemetry). Every scenario starts with the arm running, injects one
fault, asserts the state reached and how fast — in loop cycles, from the fault's ``t_mono`` (the plant's
CLOCK_MONOTONIC when it took effect) to the supervisor transition in ``status`` (the controller's
CLOCK_MONOTONIC) — checks that telemetry ``seq`` stayed continuous, and recovers. Measured values are
printed (run with ``-s``) and collected in docs/faults.md.

Timing bounds are the documented ones plus a slack of ``SLACK_CYCLES`` for a loaded 2-core machine; the
test is about the reaction, not a benchmark. Needs root; skipped with the reason otherwise, except under
CI=true, where it fails.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import queue
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.zenoh_session import free_tcp_port
from sim.netns import fifo_prefix, in_netns, multicast_netns, netns_problem

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
RATE_HZ = 500.0
PERIOD_MS = 1000.0 / RATE_HZ
SLACK_CYCLES = 15
STATES = {"init", "waiting_for_boards", "ready", "running", "safe_stop", "fault"}
SAFE = (1.5, 1.5)
TARGETS = ([0.3, -0.2, 0.2], [-0.2, 0.25, -0.15])
MEASURED: dict[str, dict[str, Any]] = {}

pytestmark = [pytest.mark.realtime, pytest.mark.netns]


def _need_netns() -> None:
    problem = netns_problem()
    if problem:
        if os.environ.get("CI") == "true":
            pytest.fail(problem + " — and CI=true, so this is a failure, not a skip")
        pytest.skip("real-time fault test " + problem)


def record(name: str, **values: Any) -> None:
    MEASURED[name] = values
    print(f"\nFAULT {name}: " + ", ".join(f"{k}={v}" for k, v in values.items()), flush=True)


class Probe:
    """A faults_probe.py process in the namespace; ``rpc`` sends one request and waits for its answer."""

    def __init__(self, ns: str, endpoints: list[str], sleep_ms: float = 0.0) -> None:
        argv = [PY, str(ROOT / "tests" / "faults_probe.py"), *sum((["--connect", e] for e in endpoints), [])]
        if sleep_ms:
            argv += ["--sleep-ms", str(sleep_ms)]
        self.proc = subprocess.Popen(in_netns(ns, argv), cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        assert json.loads(self.lines.get(timeout=20)).get("ready"), "probe did not start"

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line)

    def rpc(self, timeout: float = 15.0, **req: Any) -> dict[str, Any]:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()
        out: dict[str, Any] = json.loads(self.lines.get(timeout=timeout))
        assert "error" not in out, out
        return out

    def close(self, kill: bool = False) -> None:
        if self.proc.poll() is None:
            if kill:
                self.proc.kill()
            elif self.proc.stdin is not None:
                with contextlib.suppress(OSError, ValueError):  # the quit line; the probe does not answer it
                    self.proc.stdin.write('{"op": "quit"}\n')
                    self.proc.stdin.flush()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


class Rig:
    def __init__(self, ns: str, tmp: Path) -> None:
        self.ns = ns
        self.tmp = tmp
        self.ctl_port, self.fault_port = free_tcp_port(), free_tcp_port()
        self.ctl_ep, self.fault_ep = f"tcp/127.0.0.1:{self.ctl_port}", f"tcp/127.0.0.1:{self.fault_port}"
        group = f"239.74.{random.randrange(1, 250)}.{random.randrange(1, 250)}"
        common = f"bus:\n  interface: udp_multicast\n  channel: {group}\n"
        self.conf = tmp / "ctl.yaml"
        self.conf.write_text(common + f"zenoh:\n  listen: [{self.ctl_ep}]\n  connect: []\n"
                             "perception:\n  enabled: true\n")
        cam_conf = tmp / "cam.yaml"
        cam_conf.write_text(common + f"zenoh:\n  listen: []\n  connect: [{self.ctl_ep}]\n")
        frames = tmp / "empty.npy"
        np.save(frames, np.full((4, 120, 160), 3900, dtype=np.uint16))  # a far wall: nothing near the arm
        self.status_file = tmp / "status.json"
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self.procs["plant"] = self._start([*fifo_prefix(70), PY, "-m", "softarm", "sim", "plant", "--config",
                                          str(self.conf), "--duration", "400", "--fault-listen", self.fault_ep])
        self.procs["controller"] = self._start([PY, "-m", "softarm", "controller", "--config", str(self.conf),
                                               "--duration", "380", "--status-json", str(self.status_file)])
        self.procs["camera"] = self._start([PY, "-m", "softarm", "camera", "--config", str(cam_conf), "--source",
                                           f"file:{frames}", "--loop", "--rate", "15"])
        self.probe = Probe(ns, [self.ctl_ep, self.fault_ep])
        self.extra: list[Probe] = []
        self.outputs: dict[str, tuple[str, str]] = {}

    def _start(self, argv: list[str]) -> subprocess.Popen[str]:
        return subprocess.Popen(in_netns(self.ns, argv), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)

    # -- helpers over the probe
    def get(self, key: str, payload: Any = None, **kw: Any) -> list[Any]:
        req: dict[str, Any] = {"op": "get", "key": key}
        if isinstance(payload, bytes):
            req["hex"] = payload.hex()
        elif payload is not None:
            req["payload"] = payload if isinstance(payload, str) else json.dumps(payload)
        req.update(kw)
        replies: list[Any] = self.probe.rpc(**req)["replies"]
        return replies

    def fault(self, doc: dict[str, Any]) -> dict[str, Any]:
        r = self.get("softarm/arm1/sim/fault", doc)
        assert r and r[0]["ok"], r
        out: dict[str, Any] = r[0]
        return out

    def status(self) -> dict[str, Any]:
        r = self.get("softarm/arm1/status")
        assert r, "no status reply"
        out: dict[str, Any] = r[0]
        return out

    def cmd(self, op: str, doc: dict[str, Any] | None = None) -> dict[str, Any]:
        r = self.get(f"softarm/arm1/cmd/{op}", doc or {})
        assert r, f"no reply to {op}"
        out: dict[str, Any] = r[0]
        return out

    def wait(self, timeout: float = 5.0, after_seq: int = -1, **pred: Any) -> dict[str, Any]:
        r = self.probe.rpc(op="wait", pred=pred, after_seq=after_seq, wait_s=timeout, timeout=timeout + 10.0)
        assert r["found"], (pred, r["sample"])
        out: dict[str, Any] = r["sample"]
        return out

    def last_seq(self) -> int:
        last = self.probe.rpc(op="count")["last"]
        return int(last["seq"]) if last else -1

    def samples(self, after_seq: int) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = self.probe.rpc(op="since", seq=after_seq)["samples"]
        return out

    def ensure_running(self, target: list[float]) -> None:
        st = self.status()
        if st["state"] in ("fault", "safe_stop"):
            assert self.cmd("reset")["ok"]
        if st["state"] != "running":
            self.wait(state="ready", timeout=10.0, after_seq=self.last_seq())
        rep = self.cmd("move", {"q": target})
        assert rep["ok"], rep
        self.wait(state="running", timeout=5.0, after_seq=self.last_seq())
        time.sleep(0.3)

    def transition(self, state: str, after_t: float, reason: str = "") -> tuple[float, str]:
        """The first transition to ``state`` at or after ``after_t`` (controller clock) as (t, reason)."""
        t_end = time.monotonic() + 3.0
        while True:
            for tr in self.status()["transitions"]:
                if tr["state"] == state and tr["t"] >= after_t - 1e-3 and reason in tr["reason"]:
                    return float(tr["t"]), str(tr["reason"])
            assert time.monotonic() < t_end, (state, after_t, self.status()["transitions"])
            time.sleep(0.05)

    def assert_alive(self) -> None:
        for name, p in self.procs.items():
            assert p.poll() is None, f"{name} exited with {p.returncode}: {p.stderr.read()[-3000:] if p.stderr else ''}"

    def close(self) -> None:
        for pr in self.extra:
            pr.close(kill=True)
        self.probe.close()
        ctl = self.procs["controller"]
        if ctl.poll() is None:
            ctl.send_signal(signal.SIGTERM)
        for name in ("controller", "camera", "plant"):
            p = self.procs[name]
            if name != "controller" and p.poll() is None:
                p.send_signal(signal.SIGINT)
            try:
                out, err = p.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                out, err = p.communicate(timeout=5)
            self.outputs[name] = (out, err)


def gaps(samples: list[dict[str, Any]]) -> list[int]:
    """Sequence numbers missing between the first and the last sample."""
    seqs = sorted({s["seq"] for s in samples})
    return [x for a, b in zip(seqs, seqs[1:], strict=False) for x in range(a + 1, b)]


def assert_safe_samples(samples: list[dict[str, Any]]) -> None:
    for s in samples:
        assert s["state"] in STATES, s
        for p in (*s["p_cmd_ag"], *s["p_cmd_ant"]):
            assert p is not None and 0.0 <= p <= 4.0, s  # pressure.p_max_bar
        if s["state"] != "running":
            assert s["p_cmd_ag"] == pytest.approx([SAFE[0]] * 3) and s["p_cmd_ant"] == pytest.approx([SAFE[1]] * 3), s


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    _need_netns()
    with multicast_netns("softarm-faults") as ns:
        r = Rig(ns, tmp_path_factory.mktemp("faults"))
        try:
            r.wait(state="ready", timeout=60.0)
            yield r
        finally:
            r.close()
            if MEASURED:
                print("\nMEASURED " + json.dumps(MEASURED), flush=True)
    ctl_out, ctl_err = r.outputs["controller"]
    for name, (_, err) in r.outputs.items():
        assert "Traceback" not in err, f"{name} stderr:\n{err[-4000:]}"
    assert r.procs["controller"].returncode == 0, ctl_err[-3000:]


def _silent_like(rig: Rig, board: str, fault: str, reason: str, counter: str | None, target: list[float]) -> None:
    rig.ensure_running(target)
    before = rig.status()["bus_counters"]
    seq0 = rig.last_seq()
    inj = rig.fault({"board": board, "fault": fault})
    s = rig.wait(state="fault", timeout=3.0, after_seq=seq0)
    t_fault, why = rig.transition("fault", inj["t_mono"])
    assert reason in why, why
    cycles = (t_fault - inj["t_mono"]) * 1e3 / PERIOD_MS
    bound = math.ceil(20.0 / PERIOD_MS) + 2  # docs/supervisor.md: feedback_timeout 20 ms
    assert cycles <= bound + SLACK_CYCLES, (cycles, bound)
    time.sleep(0.2)
    rig.fault({"board": board, "fault": "clear"})
    time.sleep(0.2)
    st = rig.status()
    assert st["state"] == "fault", "a fault stays latched when the board comes back"
    if counter:
        assert st["bus_counters"][counter] > before[counter], (counter, before, st["bus_counters"])
    t_reset = time.monotonic()
    assert rig.cmd("reset")["ok"]
    rig.wait(state="ready", timeout=5.0, after_seq=rig.last_seq())
    t_ready, _ = rig.transition("ready", t_reset)
    window = rig.samples(seq0 - 1)
    assert gaps(window) == [], gaps(window)
    assert_safe_samples(window)
    record(f"{board} {fault}", detect_cycles=round(cycles, 1), detect_ms=round(cycles * PERIOD_MS, 1),
           bound_cycles=bound, reason=why, first_fault_sample_seq=s["seq"],
           reset_to_ready_ms=round((t_ready - t_reset) * 1e3, 1),
           **({counter: st["bus_counters"][counter] - before[counter]} if counter else {}))


def test_encoder_board_silent(rig: Rig) -> None:
    _silent_like(rig, "encoder", "silent", "encoder feedback stale", "stale_encoder", TARGETS[0])


def test_valve_board_silent(rig: Rig) -> None:
    _silent_like(rig, "valve_j2", "silent", "pressure feedback stale", "stale_pressure", TARGETS[1])


def test_encoder_bad_crc(rig: Rig) -> None:
    _silent_like(rig, "encoder", "bad_crc", "encoder feedback stale", "crc", TARGETS[0])


def test_valve_frozen_counter(rig: Rig) -> None:
    _silent_like(rig, "valve_j1", "frozen_counter", "pressure feedback stale", "counter_repeat", TARGETS[1])
