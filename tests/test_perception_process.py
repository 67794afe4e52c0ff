"""Perception in its own process: the shared-memory seqlocks never hand out a torn value, a snapshot crosses
intact, and a PerceptionProcess fed over Zenoh delivers prepared snapshots, goes stale and restarts when its
process dies."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import time
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from perception_helpers import small_config

from controller.control.arm_model import ArmModel
from controller.perception.cobstacle import CObstacleSnapshot, grid_axes
from controller.perception.process import PerceptionProcess, child_endpoints, set_nice
from controller.perception.shm import ChannelLayout, MetadataTooLarge, QHistory, SnapshotChannel, q_history_for
from drivers.camera.wire import DepthFrame, encode_frame
from drivers.zenoh_session import free_tcp_port, open_session
from sim.scene.camera import SimDepthCamera
from sim.scene.shapes import preset

AXES = grid_axes([1.0, 1.0, 1.0], 8)


def _snap(seq: int, fill: bool, **kw: Any) -> CObstacleSnapshot:
    occ = np.full((8, 8, 8), fill)
    return CObstacleSnapshot(occ, AXES, stamp=float(seq), seq=seq, occluded=~occ, min_distance_m=0.1 * seq,
                             stats={"update_ms": float(seq)}, **kw)


# ---------------------------------------------------------------------- QHistory


@pytest.mark.parametrize("shared", [False, True])
def test_history_answers_the_newest_entry_at_or_before_t(shared: bool) -> None:
    h = q_history_for(20.0, 3, shared=shared)
    try:
        assert h.at(1.0) is None  # no history yet
        for k in range(30):  # wraps the 20-entry ring
            h.write(float(k), np.array([k, 2 * k, 3 * k], dtype=float))
        np.testing.assert_array_equal(h.at(25.5), [25, 50, 75])
        np.testing.assert_array_equal(h.at(29.0), [29, 58, 87])
        np.testing.assert_array_equal(h.at(1e9), [29, 58, 87])
        np.testing.assert_array_equal(h.at(-5.0), [10, 20, 30])  # older than the ring: its oldest entry
    finally:
        h.close()


def _hist_reader(name: str, size: int, out: Any, ready: Any, stop: Any) -> None:
    h = QHistory.attach(name, size, 3)
    ready.set()
    torn = reads = 0
    while not stop.is_set():
        q = h.at(1e12)
        if q is not None:
            reads += 1
            if not (q[1] == 2 * q[0] and q[2] == 3 * q[0]):
                torn += 1
    out.put((reads, torn))
    h.close()


def test_history_read_from_another_process_is_never_torn() -> None:
    h = QHistory.create(64, 3)
    ctx = mp.get_context("spawn")
    out, ready, stop = ctx.Queue(), ctx.Event(), ctx.Event()
    p = ctx.Process(target=_hist_reader, args=(h.name, 64, out, ready, stop))
    p.start()
    try:
        assert ready.wait(60)
        t_end = time.monotonic() + 2.0
        k = 0
        while time.monotonic() < t_end:
            k += 1
            h.write(float(k), np.array([k, 2 * k, 3 * k], dtype=float))
        stop.set()
        reads, torn = out.get(timeout=10)
        assert reads > 100 and torn == 0
    finally:
        stop.set()
        p.join(10)
        h.close()


# ---------------------------------------------------------------------- SnapshotChannel


def test_snapshot_crosses_intact_and_once() -> None:
    ch = SnapshotChannel.create(ChannelLayout((8, 8, 8)))
    try:
        assert ch.read(AXES) == (0, None)
        s = _snap(3, True)
        ch.write(s)
        count, got = ch.read(AXES)
        assert count == 1 and got is not None
        np.testing.assert_array_equal(got.occupied, s.occupied)
        np.testing.assert_array_equal(got.occluded, s.occluded)  # type: ignore[arg-type]
        assert (got.stamp, got.seq, got.min_distance_m, dict(got.stats)) == (3.0, 3, pytest.approx(0.3),
                                                                              {"update_ms": 3.0})
        assert got.axes is AXES
        assert ch.read(AXES, after=count) == (1, None)  # nothing new
        ch.write(CObstacleSnapshot(np.zeros((8, 8, 8), bool), AXES, stamp=4.0, seq=4))
        _, nxt = ch.read(AXES, after=count)
        assert nxt is not None and nxt.occluded is None and nxt.min_distance_m is None and not nxt.occupied.any()
    finally:
        ch.close()


def test_channel_refuses_what_does_not_fit() -> None:
    ch = SnapshotChannel.create(ChannelLayout((8, 8, 8), meta_bytes=256))
    try:
        with pytest.raises(MetadataTooLarge):
            ch.write(CObstacleSnapshot(
                np.zeros((8, 8, 8), bool), AXES, stamp=1.0, stats={f"k{i}": float(i) for i in range(100)}))
        with pytest.raises(ValueError, match="grid"):
            ch.write(CObstacleSnapshot(np.zeros((4, 4, 4), bool), AXES, stamp=1.0))
        assert ch.read(AXES) == (0, None)  # nothing was published
    finally:
        ch.close()


def _channel_writer(name: str, seconds: float, ready: Any, done: Any) -> None:
    ch = SnapshotChannel.attach(name, ChannelLayout((8, 8, 8)))
    ready.set()
    k, t_end = 0, time.monotonic() + seconds
    while time.monotonic() < t_end:
        k += 1
        ch.write(_snap(k, bool(k % 2)))
    done.set()
    ch.close()


def test_snapshot_read_while_another_process_writes_is_consistent() -> None:
    ch = SnapshotChannel.create(ChannelLayout((8, 8, 8)))
    ctx = mp.get_context("spawn")
    ready, done = ctx.Event(), ctx.Event()
    p = ctx.Process(target=_channel_writer, args=(ch.name, 2.0, ready, done))
    p.start()
    try:
        assert ready.wait(60)
        seen = bad = 0
        after = 0
        while not done.is_set():
            after, s = ch.read(AXES, after=after)
            if s is None:
                continue
            seen += 1
            k = s.seq
            if not (s.occupied.all() == bool(k % 2) and s.occupied.any() == bool(k % 2)
                    and s.stamp == float(k) and s.stats["update_ms"] == float(k)):
                bad += 1
        assert seen > 10 and bad == 0
    finally:
        p.join(10)
        ch.close()


# ---------------------------------------------------------------------- the process, end to end


def test_child_dials_the_controllers_own_listener_on_loopback() -> None:
    cfg = small_config()
    z = replace(cfg.zenoh, listen=("tcp/0.0.0.0:7500",), connect=("tcp/127.0.0.1:7447",))
    assert child_endpoints(replace(cfg, zenoh=z)) == ["tcp/127.0.0.1:7500"]
    z = replace(cfg.zenoh, listen=(), connect=("tcp/127.0.0.1:7447",))
    assert child_endpoints(replace(cfg, zenoh=z)) == ["tcp/127.0.0.1:7447"]


@pytest.mark.realtime
def test_process_delivers_prepared_snapshots_goes_stale_and_restarts(tmp_path: Any) -> None:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg = small_config(grid=12, width=80, cache_dir=str(tmp_path / "cache"), stale_after_ms=300.0)
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, listen=(ep,), connect=()))
    ctl = open_session(listen=[ep], connect=[])  # the controller's session: the child's frames route through it
    cam_session = open_session(connect=[ep])
    cam = SimDepthCamera(cfg.camera, ArmModel.from_config(cfg.robot), preset("beside"))
    prepared: list[int] = []
    hist = QHistory.create(64, 3)
    hist.write(time.monotonic(), np.zeros(3))
    proc = PerceptionProcess(cfg, lambda s: prepared.append(s.seq), hist)
    stop = threading.Event()

    def camera() -> None:
        seq = 0
        while not stop.wait(0.05):
            seq += 1
            frame = DepthFrame("cam0", seq, time.time(), cfg.camera.depth_unit_m, cam.render_counts(np.zeros(3)))
            cam_session.put(proc.key, encode_frame(frame))

    th = threading.Thread(target=camera, daemon=True)
    try:
        proc.warm_up()
        proc.start()
        th.start()
        t_end = time.monotonic() + 20.0
        while (proc.latest() is None or len(prepared) < 3) and time.monotonic() < t_end:
            time.sleep(0.05)
        snap = proc.latest()
        assert snap is not None and snap.occupied.shape == (12, 12, 12) and snap.occupied.any()
        assert prepared and prepared[-1] <= snap.seq and not proc.vision_stale()
        st = proc.stats()
        assert st["process_alive"] == 1.0 and st["snapshots_received"] >= 3
        t_end = time.monotonic() + 5.0  # the child's status (every 0.5 s) says the nice value it runs at
        while "process_nice" not in st and time.monotonic() < t_end:
            time.sleep(0.1)
            st = proc.stats()
        allowed = {float(cfg.perception.nice)}  # root may lower it; anyone else may also be refused
        if os.geteuid() != 0:
            allowed.add(float(os.getpriority(os.PRIO_PROCESS, 0)))
        assert st["process_nice"] in allowed

        pid = proc._proc.pid  # noqa: SLF001 - the test kills the child it is about
        os.kill(pid, signal.SIGKILL)
        t_end = time.monotonic() + 5.0
        while not proc.vision_stale() and time.monotonic() < t_end:
            time.sleep(0.02)
        assert proc.vision_stale()
        t_end = time.monotonic() + 30.0
        n0 = len(prepared)
        while (proc.restarts < 1 or len(prepared) == n0) and time.monotonic() < t_end:
            time.sleep(0.05)
        assert proc.restarts == 1 and len(prepared) > n0 and not proc.vision_stale()
    finally:
        stop.set()
        th.join(2)
        proc.stop()
        hist.close()
        cam_session.close()
        ctl.close()


def _nice_in_child(values: list[int], out: Any) -> None:
    out.send([(set_nice(v), os.getpriority(os.PRIO_PROCESS, 0)) for v in values])


def test_set_nice_is_absolute_and_says_why_when_refused(monkeypatch: pytest.MonkeyPatch,
                                                         caplog: pytest.LogCaptureFixture) -> None:
    ctx = mp.get_context("spawn")  # a child of its own: this test process keeps its priority
    a, b = ctx.Pipe()
    child = ctx.Process(target=_nice_in_child, args=([3, 3, 5], b))
    child.start()
    got = a.recv()
    child.join(10)
    assert got == [("", 3), ("", 3), ("", 5)]  # absolute, not os.nice's increment: 3 twice stays 3

    def refuse(*_a: Any) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "getpriority", lambda *_a: 0)
    monkeypatch.setattr(os, "setpriority", refuse)
    why = set_nice(-5)
    assert "Operation not permitted" in why and "LimitNICE" in why and "perception.nice: 0" in why
    assert any("nice -5 refused" in r.getMessage() for r in caplog.records)
