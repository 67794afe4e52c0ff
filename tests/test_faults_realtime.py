"""Faults and fuzzing in the real-time, multi-process setup (issue 7 items 3 and 6; docs/faults.md).

One rig for the whole module, inside a network namespace the test creates and deletes
(docs/design.md#buses-on-one-host):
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
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.config import load_config
from drivers.zenoh_session import free_tcp_port
from sim.procs.netns import fifo_prefix, in_netns, multicast_netns, netns_problem

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
RATE_HZ = 500.0
PERIOD_MS = 1000.0 / RATE_HZ
SLACK_CYCLES = 15
STATES = {"init", "waiting_for_boards", "ready", "running", "safe_stop", "fault"}
SAFE = (1.5, 1.5)
TARGETS = ([0.3, -0.2, 0.2], [-0.2, 0.25, -0.15])
MEASURED: dict[str, dict[str, Any]] = {}
LOAD_ATTEMPTS = 3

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
        # the development switch: these tests fuzz the controller's own parsing from an anonymous peer
        # (the authenticated path is the demo's, tests/test_demo_realtime.py; the ACL's, test_security_acl.py)
        self.conf.write_text(common + f"zenoh:\n  listen: [{self.ctl_ep}]\n  connect: []\n"
                             "  allow_unauthenticated: true\nperception:\n  enabled: true\n"
                             f"flight_recorder:\n  dir: {tmp / 'flight'}\n")  # the dumps stay in the temp dir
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
        if not r["found"]:
            st = self.status()
            raise AssertionError(f"telemetry never showed {pred} in {timeout} s: last {r['sample']}; "
                                 f"transitions {st['transitions'][-4:]}; boards {st['boards']}")
        out: dict[str, Any] = r["sample"]
        return out

    def last_seq(self) -> int:
        last = self.probe.rpc(op="count")["last"]
        return int(last["seq"]) if last else -1

    def samples(self, after_seq: int) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = self.probe.rpc(op="since", seq=after_seq)["samples"]
        return out

    def ensure_running(self, target: list[float]) -> None:
        """From whatever state (a previous scenario may have failed half-way): faults off, reset, move.
        A few attempts: on a loaded host a stale-feedback fault can land between reset and move."""
        self.fault({"clear": "all"})
        self.fault({"frames": [{"id": 0x100, "data": "00" * 8, "error_frame": True}]})  # "restarted": no bus-off
        why: Any = None
        for _ in range(8):
            st = self.status()
            if st["state"] in ("fault", "safe_stop"):
                self.cmd("reset")
            if st["state"] != "running":
                r = self.probe.rpc(op="wait", pred={"state": "ready"}, after_seq=self.last_seq(), wait_s=5.0,
                                   timeout=15.0)
                if not r["found"]:
                    why = ("not ready after a reset", st["state"], self.status()["transitions"][-4:])
                    continue
            rep = self.cmd("move", {"q": target})
            if not rep["ok"]:
                why = rep
                continue
            r = self.probe.rpc(op="wait", pred={"state": "running"}, after_seq=self.last_seq(), wait_s=3.0,
                               timeout=15.0)
            time.sleep(0.3)
            if r["found"] and self.status()["state"] == "running":
                return
            why = self.status()["transitions"][-3:]
        raise AssertionError(f"could not get the arm running: {why}")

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


def assert_seq(window: list[dict[str, Any]]) -> None:
    """Telemetry ``seq`` continuous: the controller's own queue must lose nothing (checked for the whole run
    at teardown: ``telemetry.dropped == 0``); Zenoh's DROP congestion control (docs/telemetry.md) may lose
    the odd sample on a loaded host — allowed up to 2 % of a window, and printed."""
    g = gaps(window)
    if g:
        print(f"\n  zenoh-dropped samples in window: {g}", flush=True)
    assert len(g) <= max(1, len(window) // 50), g


def assert_safe_samples(samples: list[dict[str, Any]]) -> None:
    for s in samples:
        assert s["state"] in STATES, s
        for p in (*s["p_cmd_ag"], *s["p_cmd_ant"]):
            assert p is not None and 0.0 <= p <= 4.0, s  # pressure.p_max_bar
        if s["state"] != "running":
            assert s["p_cmd_ag"] == pytest.approx([SAFE[0]] * 3) and s["p_cmd_ant"] == pytest.approx([SAFE[1]] * 3), s


def once_more_on_load_fault(rig: Rig, scenario: Callable[..., None], *args: Any) -> None:
    """For scenarios that expect ``running`` throughout: a stale-feedback fault the scenario did not cause
    (the simulated boards answering late under host load: docs/faults.md)
    is retried (``LOAD_ATTEMPTS`` in all), each reported in the output; any other failure fails at once."""
    for attempt in range(1, LOAD_ATTEMPTS + 1):
        try:
            scenario(rig, *args)
            return
        except AssertionError:
            st = rig.status()
            if attempt == LOAD_ATTEMPTS or not (st["state"] == "fault" and "feedback stale" in st["reason"]):
                raise
            name = f"{scenario.__name__}{args}"
            print(f"\nLOAD FAULT during {name}: {st['reason']}; attempt {attempt + 1}", flush=True)
            MEASURED.setdefault("_load_faults", {}).setdefault(name, []).append(st["reason"])


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    _need_netns()
    with multicast_netns("softarm-faults") as ns:
        r = Rig(ns, tmp_path_factory.mktemp("faults"))
        try:
            t0 = time.monotonic()
            r.wait(state_in=["ready", "running", "fault"], timeout=60.0)  # boards answered (perhaps a
            r.ensure_running(TARGETS[0])                                   # load fault since: reset)
            print(f"\nrig ready after {time.monotonic() - t0:.1f} s", flush=True)
            yield r
        finally:
            r.close()
            if MEASURED:
                print("\nMEASURED " + json.dumps(MEASURED), flush=True)
    ctl_out, ctl_err = r.outputs["controller"]
    for name, (_, err) in r.outputs.items():
        assert "Traceback" not in err, f"{name} stderr:\n{err[-4000:]}"
    assert r.procs["controller"].returncode == 0, ctl_err[-3000:]
    final = json.loads(r.status_file.read_text())
    assert final["telemetry"]["dropped"] == 0, final["telemetry"]  # nothing lost before publication
    print(f"\nrig final: telemetry {final['telemetry']}, loop overruns {final['loop']['overruns']}, "
          f"missed {final['loop']['missed_periods']}, bus counters {final['bus_counters']}", flush=True)


def _reset_to_ready_ms(rig: Rig) -> float:
    """Send reset and wait for ``ready``; how long it took (ms)."""
    t_reset = time.monotonic()
    assert rig.cmd("reset")["ok"]
    rig.wait(state="ready", timeout=5.0, after_seq=rig.last_seq())
    t_ready, _ = rig.transition("ready", t_reset)
    return round((t_ready - t_reset) * 1e3, 1)


def _check_window(rig: Rig, seq0: int) -> list[dict[str, Any]]:
    """Telemetry since ``seq0``: no gap in seq, and safe pressures in every non-running sample."""
    window = rig.samples(seq0 - 1)
    assert_seq(window)
    assert_safe_samples(window)
    return window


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
    reset_ms = _reset_to_ready_ms(rig)
    _check_window(rig, seq0)
    record(f"{board} {fault}", detect_cycles=round(cycles, 1), detect_ms=round(cycles * PERIOD_MS, 1),
           bound_cycles=bound, reason=why, first_fault_sample_seq=s["seq"],
           reset_to_ready_ms=reset_ms,
           **({counter: st["bus_counters"][counter] - before[counter]} if counter else {}))


def test_encoder_board_silent(rig: Rig) -> None:
    once_more_on_load_fault(rig, _silent_like, "encoder", "silent", "encoder feedback stale", "stale_encoder",
                            TARGETS[0])


def test_valve_board_silent(rig: Rig) -> None:
    once_more_on_load_fault(rig, _silent_like, "valve_j2", "silent", "pressure feedback stale", "stale_pressure",
                            TARGETS[1])


def test_encoder_bad_crc(rig: Rig) -> None:
    once_more_on_load_fault(rig, _silent_like, "encoder", "bad_crc", "encoder feedback stale", "crc", TARGETS[0])


def test_valve_frozen_counter(rig: Rig) -> None:
    once_more_on_load_fault(rig, _silent_like, "valve_j1", "frozen_counter", "pressure feedback stale",
                            "counter_repeat", TARGETS[1])


def _err(cls: int, d1: int = 0) -> dict[str, Any]:
    """A socketcan-style error frame: class bits in the id, controller detail in data[1]."""
    return {"id": cls, "data": bytes([0, d1, 0, 0, 0, 0, 0, 0]).hex(), "error_frame": True}


def test_error_frames_then_bus_off(rig: Rig) -> None:
    once_more_on_load_fault(rig, _error_frames_then_bus_off)


def _error_frames_then_bus_off(rig: Rig) -> None:
    rig.ensure_running(TARGETS[0])
    before = rig.status()["bus_counters"]
    seq0 = rig.last_seq()
    rig.fault({"frames": [_err(0x004, 0x0C)] * 5})  # controller problem: error warning (rx + tx)
    time.sleep(0.3)
    st = rig.status()
    n_err = st["bus_counters"]["error_frame"] - before["error_frame"]
    assert n_err >= 1 and st["state"] == "running", (n_err, st["state"], st["reason"])
    inj = rig.fault({"frames": [_err(0x040)]})  # bus-off
    rig.wait(state="fault", timeout=3.0, after_seq=seq0)
    t_fault, why = rig.transition("fault", inj["t_mono"])
    assert "bus-off" in why, why
    cycles = (t_fault - inj["t_mono"]) * 1e3 / PERIOD_MS
    assert cycles <= 2 + SLACK_CYCLES, cycles
    rig.fault({"frames": [_err(0x100)]})  # controller restarted: bus-off cleared
    time.sleep(0.1)
    reset_ms = _reset_to_ready_ms(rig)
    _check_window(rig, seq0)
    record("error frames / bus-off", warning_frames_counted=n_err, state_after_warnings="running",
           detect_cycles=round(cycles, 1), detect_ms=round(cycles * PERIOD_MS, 1), reason=why,
           reset_to_ready_ms=reset_ms)


def test_boards_stall_100ms(rig: Rig) -> None:
    once_more_on_load_fault(rig, _boards_stall_100ms)


def _boards_stall_100ms(rig: Rig) -> None:
    """The boards (and plant) freeze for 100 ms: nothing answered, nothing sent."""
    rig.ensure_running(TARGETS[1])
    seq0 = rig.last_seq()
    inj = rig.fault({"stall_ms": 100})
    rig.wait(state="fault", timeout=3.0, after_seq=seq0)
    t_fault, why = rig.transition("fault", inj["t_mono"])
    assert "feedback stale" in why, why
    cycles = (t_fault - inj["t_mono"]) * 1e3 / PERIOD_MS
    assert cycles <= math.ceil(20.0 / PERIOD_MS) + 2 + SLACK_CYCLES, cycles
    time.sleep(0.2)
    reset_ms = _reset_to_ready_ms(rig)
    _check_window(rig, seq0)
    record("boards stall 100 ms", detect_cycles=round(cycles, 1), detect_ms=round(cycles * PERIOD_MS, 1),
           reason=why, reset_to_ready_ms=reset_ms)


def _status_until(rig: Rig, pred: Callable[[dict[str, Any]], bool], timeout_s: float = 4.0) -> dict[str, Any]:
    """The status, polled until ``pred`` holds on it or ``timeout_s`` passed (then the last one, for the
    caller's assertions to fail on): a status record reuses the telemetry publisher's once-a-second loop
    percentiles for up to 1.5 s (``loop.percentiles_age_s``; the counters are always current), so one taken
    0.5 s after a stall may not have the stall in its maxima yet."""
    deadline = time.monotonic() + timeout_s
    while True:
        st = rig.status()
        if pred(st) or time.monotonic() > deadline:
            return st
        time.sleep(0.1)


def _stop_controller(rig: Rig, seconds: float) -> tuple[float, float]:
    pid = rig.procs["controller"].pid  # ip netns exec execs: this is the controller itself
    t0 = time.monotonic()
    os.kill(pid, signal.SIGSTOP)
    time.sleep(seconds)
    t1 = time.monotonic()
    os.kill(pid, signal.SIGCONT)
    return t0, t1


@pytest.mark.parametrize("stall_ms", [30, 100])
def test_vm_stall(rig: Rig, stall_ms: int) -> None:
    """SIGSTOP/SIGCONT of the controller: overruns counted, skip-ahead (no burst), state consistent. Below
    the boards' watchdog (50 ms) the arm rides through; above it the boards latch SAFE and the supervisor
    faults on their EMCY in the first cycle after the stall."""
    rig.ensure_running(TARGETS[stall_ms == 100])
    lp0 = rig.status()["loop"]
    seq0 = rig.last_seq()
    t_stop, t_cont = _stop_controller(rig, stall_ms / 1000.0)
    time.sleep(0.5)
    # the stall shows in the maxima once a status carries percentiles computed after it
    st = _status_until(rig, lambda s: max(s["loop"]["lateness_us"]["max"], s["loop"]["compute_us"]["max"])
                       >= 0.8 * stall_ms * 1e3)
    lp1 = st["loop"]
    overruns, missed = lp1["overruns"] - lp0["overruns"], lp1["missed_periods"] - lp0["missed_periods"]
    stopped_cycles = (t_cont - t_stop) * 1e3 / PERIOD_MS
    assert overruns >= 1 and missed >= stopped_cycles - 3, (overruns, missed, stopped_cycles)
    # the stop lands in the sleep (lateness) or in the body (compute time), whichever was running
    worst = max(lp1["lateness_us"]["max"], lp1["compute_us"]["max"])
    assert worst >= 0.8 * stall_ms * 1e3, (lp1["lateness_us"], lp1["compute_us"])
    window = _check_window(rig, seq0)
    # skip-ahead: cycle numbers keep their decimation step, time jumps once by about the stall
    cyc = [s["cycle"] for s in window]
    assert all(b - a == 10 for a, b in zip(cyc, cyc[1:], strict=False)), cyc
    dt = max(b["t"] - a["t"] for a, b in zip(window, window[1:], strict=False))
    assert dt >= 0.8 * stall_ms / 1000.0, dt
    dq = max(abs(x - y) for a, b in zip(window, window[1:], strict=False) for x, y in zip(a["q"], b["q"], strict=True))
    assert dq < 0.3, dq  # the arm keeps moving under the last setpoints while the controller is stopped
    out: dict[str, Any] = {"stopped_ms": round((t_cont - t_stop) * 1e3, 1), "overruns": overruns,
                           "missed_periods": missed, "max_sample_dt_ms": round(dt * 1e3, 1)}
    if stall_ms < 50:
        assert st["state"] == "running", (st["state"], st["reason"])
        out["state"] = "running"
    else:
        assert st["state"] == "fault" and ("EMCY error 0x01" in st["reason"] or "OPERATIONAL" in st["reason"]), st
        t_fault, why = rig.transition("fault", t_stop)
        # the detecting cycle is the first after SIGCONT; it may carry a `now` sampled just before the stop
        after = max(0.0, (t_fault - t_cont) * 1e3 / PERIOD_MS)
        out.update(state="fault", reason=why, detect_cycles_after_resume=round(after, 1),
                   reset_to_ready_ms=_reset_to_ready_ms(rig))
    record(f"controller stall {stall_ms} ms", **out)


def _camera_frames_stop(rig: Rig) -> None:
    """Frames stop (camera process stopped): the vision-lost fallback (remembered map, protective stop, the
    reference slowed) without a fault; frames return: back to normal."""
    rig.ensure_running(TARGETS[0])
    st = rig.status()
    assert st["vision"]["attached"] and st["vision"]["stale"] is False, st["vision"]
    cam = rig.procs["camera"].pid
    seq0 = rig.last_seq()
    t_stop = time.monotonic()
    os.kill(cam, signal.SIGSTOP)
    try:
        rig.wait(vision_stale=True, timeout=3.0, after_seq=seq0)
        st = rig.status()
        assert st["state"] == "running" and st["vision"]["speed_scale"] == pytest.approx(0.5), st["vision"]
        ev = [e for e in st["vision"]["events"] if e["stale"] and e["t"] >= t_stop - 1e-3]
        assert ev, st["vision"]
        detect_ms = (ev[0]["t"] - t_stop) * 1e3
        rep = rig.cmd("move", {"q": TARGETS[1]})  # still commandable, at the lower speed limit
        assert rep["ok"], rep
        time.sleep(0.2)
    finally:
        t_cont = time.monotonic()
        os.kill(cam, signal.SIGCONT)
    seq1 = rig.last_seq()
    rig.wait(vision_stale=False, timeout=3.0, after_seq=seq1)
    st = rig.status()
    back = [e for e in st["vision"]["events"] if not e["stale"] and e["t"] >= t_cont - 1e-3]
    # vision no longer limits the reference; a loop degraded by overruns on a loaded host still may
    # (loop.degrade_*, docs/supervisor.md "Overruns") — that is the other safety function, not vision's
    expected = load_config(rig.conf).loop.degrade_speed_scale if st["loop"]["degraded"] else 1.0
    assert back and st["vision"]["speed_scale"] == expected and st["state"] == "running", (st["vision"],
                                                                                          st["loop"]["degraded"])
    window = rig.samples(seq0 - 1)
    assert_seq(window)
    assert_safe_samples(window)
    assert all(s["state"] == "running" for s in window), {s["state"] for s in window}
    record("camera frames stop", detect_ms=round(detect_ms, 1), detect_cycles=round(detect_ms / PERIOD_MS, 1),
           stale_after_ms=250, state="running (fallback)", recover_ms=round((back[0]["t"] - t_cont) * 1e3, 1))


def _rand(rng: random.Random, n: int) -> list[str]:
    return [rng.randbytes(rng.randrange(1, 300)).hex() for _ in range(n)]


def _latest_loop(rig: Rig, timeout: float = 5.0) -> dict[str, Any]:
    """The newest telemetry/loop document (published at 1 Hz: a rig started a moment ago may have none yet)."""
    t_end = time.monotonic() + timeout
    while True:
        loop = rig.probe.rpc(op="since", seq=10**9)["loop"]
        if loop is not None or time.monotonic() > t_end:
            assert loop is not None, f"no telemetry/loop within {timeout} s"
            return dict(loop)
        time.sleep(0.1)


def _garbage_on_command_and_depth_keys(rig: Rig) -> None:
    rig.ensure_running(TARGETS[1])
    rng = random.Random(3)
    seq0 = rig.last_seq()
    t0 = rig.status()["transitions"][-1]["t"]
    loop0 = _latest_loop(rig)
    per0 = rig.status()["vision"]["perception"]
    n = 0
    for key in ("cmd/move", "cmd/stiffness", "cmd/bogus"):
        bad = [*_rand(rng, 20), b'{"q": [9, 9, 9]}'.hex(), b'{"q": [1e999, 0, 0]}'.hex(), b'[]'.hex(),
               b'{"policy": "nope"}'.hex(), b'{"q": [0, 0, 0], "x": 1}'.hex()]
        rig.probe.rpc(op="put", key=f"softarm/arm1/{key}", hex_list=bad)
        n += len(bad)
    replies = [rig.get("softarm/arm1/cmd/move", rng.randbytes(64))[0] for _ in range(3)]
    assert all(r["ok"] is False and r["reason"] for r in replies), replies
    depth = [*_rand(rng, 15), (b"SADF\x01\x00\x34\x00" + bytes(60)).hex(), b"SADF".hex()]
    # paced: the worker's input is one slot (newest wins), so a burst would mostly be overwritten unread
    rig.probe.rpc(op="put", key="softarm/arm1/camera/cam0/depth", hex_list=depth, interval_s=0.03)
    time.sleep(1.3)  # telemetry/loop is 1 Hz
    loop1 = _latest_loop(rig)
    st = rig.status()
    rejected = loop1["commands_rejected"] - loop0["commands_rejected"]
    assert rejected >= n + len(replies) - 2, (rejected, n)  # every one refused (a put may be lost, not accepted)
    per1 = st["vision"]["perception"]
    depth_rej = per1["frames_rejected"] - per0["frames_rejected"]
    assert depth_rej >= len(depth) // 2, (per0, per1)  # one slot: a newer frame may overwrite one unread
    # no state change and no vision loss; a note of the loop's degraded mode (a loaded host's overruns slow the
    # reference, docs/supervisor.md "Overruns") is logged in transitions too, and is not what this checks
    later = [t for t in st["transitions"] if t["t"] > t0]
    assert st["state"] == "running" and all(t["state"] == "running" and "vision" not in t["reason"]
                                            for t in later), st["transitions"][-3:]
    assert st["vision"]["stale"] is False
    window = rig.samples(seq0 - 1)
    assert_seq(window)
    assert_safe_samples(window)
    record("garbage on cmd and depth keys", commands_sent=n + len(replies), commands_rejected=rejected,
           depth_sent=len(depth), depth_rejected=depth_rej,
           depth_reasons={k: v - per0.get(k, 0) for k, v in per1.items() if k.startswith("rejected_")},
           state="running, no transition")


def _wait_count(p: Probe, n: int, timeout: float) -> float:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if p.rpc(op="count")["n"] >= n:
            return time.monotonic() - t0
        time.sleep(0.02)
    raise AssertionError(f"subscriber got fewer than {n} samples in {timeout} s")


def _zenoh_peer_goes_away_and_comes_back(rig: Rig) -> None:
    rig.ensure_running(TARGETS[0])
    seq0 = rig.last_seq()
    first = Probe(rig.ns, [rig.ctl_ep])
    rig.extra.append(first)
    t_first = _wait_count(first, 5, 5.0)
    first.close(kill=True)  # gone without a goodbye
    time.sleep(0.5)
    t_start = time.monotonic()
    again = Probe(rig.ns, [rig.ctl_ep])
    rig.extra.append(again)
    t_again = _wait_count(again, 5, 5.0) + (time.monotonic() - t_start) * 0  # time to 5 samples
    again.close()
    rig.assert_alive()
    st = rig.status()
    assert st["state"] == "running", st["reason"]
    window = rig.samples(seq0 - 1)
    assert_seq(window)
    record("zenoh peer away and back", first_5_samples_s=round(t_first, 2), again_5_samples_s=round(t_again, 2),
           main_probe_gaps=0, state="running")


def _stalled_telemetry_subscriber(rig: Rig) -> None:
    """A subscriber whose callback sleeps 200 ms per sample: the loop and the other subscribers don't care."""
    rig.ensure_running(TARGETS[1])

    def window_stats(seconds: float) -> dict[str, Any]:
        seq = rig.last_seq()
        d0 = rig.status()["telemetry"]["dropped"]
        time.sleep(seconds)
        w = rig.samples(seq)
        lat = np.array([s["lateness_us"] for s in w])
        return {"overruns_per_s": (w[-1]["overruns"] - w[0]["overruns"]) / seconds,
                "lateness_p99_us": round(float(np.percentile(lat, 99)), 1), "gaps": len(gaps(w)),
                "queue_dropped": rig.status()["telemetry"]["dropped"] - d0, "n": len(w)}

    base = window_stats(2.0)
    slow = Probe(rig.ns, [rig.ctl_ep], sleep_ms=200)
    rig.extra.append(slow)
    try:
        during = window_stats(3.0)
        slow_n = slow.rpc(op="count", timeout=30)["n"]
    finally:
        slow.close(kill=True)
    after = window_stats(2.0)
    assert during["gaps"] <= max(1, during["n"] // 50) and during["queue_dropped"] == 0, during
    # "normal" on a shared 2-core VM is noisy: compare with the worse of the windows before and after
    normal = max(base["overruns_per_s"], after["overruns_per_s"])
    assert during["overruns_per_s"] <= 3 * normal + 10, (base, during, after)
    st = rig.status()
    assert st["state"] == "running", st["transitions"][-3:]
    record("stalled telemetry subscriber", baseline=base, during=during, after=after, slow_subscriber_received=slow_n,
           published_during=during["n"])



def test_camera_frames_stop(rig: Rig) -> None:
    once_more_on_load_fault(rig, _camera_frames_stop)


def test_garbage_on_command_and_depth_keys(rig: Rig) -> None:
    once_more_on_load_fault(rig, _garbage_on_command_and_depth_keys)


def test_zenoh_peer_goes_away_and_comes_back(rig: Rig) -> None:
    once_more_on_load_fault(rig, _zenoh_peer_goes_away_and_comes_back)


def test_stalled_telemetry_subscriber(rig: Rig) -> None:
    once_more_on_load_fault(rig, _stalled_telemetry_subscriber)


def test_fuzz_can_and_zenoh_at_running_service(rig: Rig) -> None:
    """Random CAN frames and random Zenoh payloads for ~2 s at the running service: it stays up, the drop
    counters by reason rise, no exception escapes, valves stay within limits, the state is a defined one."""
    rig.ensure_running(TARGETS[0])
    before = rig.status()["bus_counters"]
    seq0 = rig.last_seq()
    fz = [PY, "-m", "sim.faults.fuzz"]
    can_p = subprocess.Popen(in_netns(rig.ns, [*fz, "can", "--config", str(rig.conf), "--count", "3000",
                                               "--rate", "1500", "--seed", "7"]),
                             cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    z_p = subprocess.Popen(in_netns(rig.ns, [*fz, "zenoh", "--connect", rig.ctl_ep, "--count", "600", "--rate",
                                             "300", "--seed", "7"]),
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    c_out, c_err = can_p.communicate(timeout=30)
    z_out, z_err = z_p.communicate(timeout=30)
    assert can_p.returncode == 0 and z_p.returncode == 0, (c_err[-2000:], z_err[-2000:])
    can_stats, z_stats = json.loads(c_out.strip().splitlines()[-1]), json.loads(z_out.strip().splitlines()[-1])
    time.sleep(0.3)
    rig.assert_alive()
    st = rig.status()
    delta = {k: st["bus_counters"][k] - before[k] for k in ("crc", "wrong_length", "unexpected_id", "counter_repeat",
                                                              "rx_ok", "fault_frames")}
    for k in ("crc", "wrong_length", "unexpected_id"):
        assert delta[k] > 0, delta
    assert st["state"] in STATES
    window = rig.samples(seq0 - 1)
    assert_safe_samples(window)
    states = sorted({s["state"] for s in window})
    trans = [t for t in st["transitions"] if t["t"] >= window[0]["t"]]
    rig.ensure_running(TARGETS[1])  # and it still works afterwards
    record("fuzz", can_sent=can_stats["sent"], can_crc_valid_by_chance=can_stats["crc_valid"],
           zenoh_sent=z_stats["sent"], counters=delta, states_seen=states,
           transitions=[(t["state"], t["reason"]) for t in trans], gaps=len(gaps(window)))
