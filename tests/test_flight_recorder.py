"""Flight recorder: the dump holds exactly the window around the trigger, continuous, nothing lost."""

from __future__ import annotations

import json
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from controller.service.flight_recorder import FlightRecorder

RATE = 500.0


def _row(k: int) -> dict[str, np.ndarray | float | int]:
    """A sample whose every value encodes its index, so any loss, repeat or tear shows."""
    base = np.array([1.0, 2.0, 3.0]) * k
    return {"t": k / RATE, "state": k % 5, "q": base * 1e-3, "qd": base * 2e-3, "q_ref": base * 3e-3,
            "tau": base * 4e-3, "f_r": -base, "p_cmd_ag": base + 0.1, "p_cmd_ant": base + 0.2,
            "p_meas_ag": base + 0.3, "p_meas_ant": base + 0.4, "pt": base + 0.5}


def _record(fr: FlightRecorder, start: int, stop: int) -> None:
    for k in range(start, stop):
        fr.record(**_row(k))  # type: ignore[arg-type]


def _load(npz: Path) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    with np.load(npz) as z:
        data = {k: z[k] for k in z.files}
    return data, json.loads(npz.with_suffix(".json").read_text())


def _check_values(data: dict[str, np.ndarray]) -> None:
    for j, k in enumerate(data["index"]):
        row = _row(int(k))
        assert data["t"][j] == row["t"] and data["state"][j] == row["state"]
        for f in ("q", "qd", "q_ref", "tau", "f_r", "pt"):
            np.testing.assert_array_equal(data[f][j], row[f])
        np.testing.assert_array_equal(data["p_cmd"][j], [row["p_cmd_ag"], row["p_cmd_ant"]])
        np.testing.assert_array_equal(data["p_meas"][j], [row["p_meas_ag"], row["p_meas_ant"]])


def test_dump_is_exactly_the_window_around_the_trigger(tmp_path: Path) -> None:
    fr = FlightRecorder(tmp_path / "flight", RATE, pre_s=2.0, post_s=1.0, state_names=["a", "b", "c", "d", "e"])
    _record(fr, 0, 3000)
    assert fr.trigger("encoder board silent", 3000 / RATE)
    _record(fr, 3000, 3499)
    assert fr.flush(2.0) and fr.dumps == []  # one post-fault sample still to come: nothing written yet
    _record(fr, 3499, 4200)                   # the loop goes on recording while the thread writes
    assert fr.flush(5.0)
    assert len(fr.dumps) == 1
    data, side = _load(fr.dumps[0])
    np.testing.assert_array_equal(data["index"], np.arange(3000 - 1000, 3000 + 500))
    _check_values(data)
    assert side["reason"] == "encoder board silent" and side["trigger_index"] == 3000
    assert side["samples"] == 1500 and side["complete"] is True and side["torn"] is False
    assert side["first_index"] == 2000 and side["last_index"] == 3499
    assert side["state_names"] == ["a", "b", "c", "d", "e"]
    assert not list(tmp_path.rglob("*.tmp"))  # written atomically: no temporary left behind
    fr.close()


def test_triggers_during_the_post_window_join_the_open_dump(tmp_path: Path) -> None:
    fr = FlightRecorder(tmp_path, RATE, pre_s=0.5, post_s=0.5)
    _record(fr, 0, 1000)
    assert fr.trigger("bus-off", 2.0)
    _record(fr, 1000, 1100)
    assert not fr.trigger("valve board silent", 2.2)   # same incident
    _record(fr, 1100, 1300)
    assert fr.trigger("joint limit", 2.6)               # a new one
    _record(fr, 1300, 1700)
    assert fr.flush(5.0)
    assert len(fr.dumps) == 2
    (d1, s1), (d2, s2) = (_load(p) for p in fr.dumps)
    np.testing.assert_array_equal(d1["index"], np.arange(750, 1250))
    np.testing.assert_array_equal(d2["index"], np.arange(1050, 1550))
    assert s1["also"] == ["valve board silent"] and s2["reason"] == "joint limit"
    _check_values(d1)
    _check_values(d2)
    fr.close()


def test_early_trigger_and_shutdown_write_what_there_is(tmp_path: Path) -> None:
    fr = FlightRecorder(tmp_path, RATE, pre_s=2.0, post_s=2.0)
    _record(fr, 0, 100)
    fr.trigger("start-up fault", 0.2)
    _record(fr, 100, 400)  # SIGTERM arrives before the post window is full
    fr.close()
    assert len(fr.dumps) == 1
    data, side = _load(fr.dumps[0])
    np.testing.assert_array_equal(data["index"], np.arange(0, 400))
    assert side["complete"] is False and side["torn"] is False
    _check_values(data)


def test_a_failing_disk_never_reaches_the_caller(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("x")
    fr = FlightRecorder(blocker, RATE, pre_s=0.1, post_s=0.1)
    _record(fr, 0, 100)
    fr.trigger("fault", 0.2)
    _record(fr, 100, 200)
    assert fr.flush(5.0)
    assert fr.errors == 1 and fr.dumps == [] and fr.count == 200
    fr.close()


def test_a_lapped_window_is_reported_torn(tmp_path: Path) -> None:
    fr = FlightRecorder(tmp_path, RATE, pre_s=0.1, post_s=0.1)
    _record(fr, 0, 50)
    _record(fr, 50, 50 + fr.capacity + 10)
    data, torn = fr.window(50, 50 + fr.post)
    assert torn


def test_record_allocates_nothing_per_cycle(tmp_path: Path) -> None:
    fr = FlightRecorder(tmp_path, RATE, pre_s=1.0, post_s=1.0)
    row = _row(7)
    _record(fr, 0, 10)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for _ in range(5000):
        fr.record(**row)  # type: ignore[arg-type]
    after, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert after - before < 4096 and peak - before < 4096
    assert fr.count == 5010


@pytest.mark.parametrize("post_s", [0.0])
def test_zero_post_window_dumps_at_once(tmp_path: Path, post_s: float) -> None:
    fr = FlightRecorder(tmp_path, RATE, pre_s=0.2, post_s=post_s)
    _record(fr, 0, 300)
    fr.trigger("stop", 0.6)
    assert fr.flush(5.0)
    data, side = _load(fr.dumps[0])
    np.testing.assert_array_equal(data["index"], np.arange(200, 300))
    assert side["complete"] is True
    fr.close()


def test_lockstep_fault_dump_from_the_real_service(tmp_path: Path) -> None:
    """The service's own arrays through ServiceTap: a silent encoder board → fault → one dump around it."""
    from controller.config import load_config
    from controller.service.flight_recorder import ServiceTap
    from controller.service.supervisor import State
    from sim.runners.lockstep import LockstepRunner

    cfg = load_config()
    r = LockstepRunner(cfg, record_s=5.0)
    try:
        svc = r.service
        fr = FlightRecorder(tmp_path, r.service.rate_hz, pre_s=0.5, post_s=0.2)
        tap = ServiceTap(fr, svc)
        inner = svc.cycle

        def cycle(now: float) -> None:
            inner(now)
            tap.after_cycle(now)

        svc.cycle = cycle  # type: ignore[method-assign]  # what the lead wires into ControllerService.cycle
        r.start()
        r.move((0.3, -0.2, 0.1), hold_s=0.3)
        assert svc.supervisor.state == State.RUNNING
        r.boards.faults(cfg.boards.encoder_node_id).silent = True
        assert r.wait_state(State.FAULT, 1.0)
        r.run(0.3)
        assert fr.flush(5.0) and len(fr.dumps) == 1
        data, side = _load(fr.dumps[0])
    finally:
        r.close()
    assert side["complete"] is True and side["reason"].startswith("fault: encoder feedback stale")
    idx = data["index"]
    np.testing.assert_array_equal(idx, np.arange(idx[0], idx[0] + fr.pre + fr.post))
    names = side["state_names"]
    states = [names[c] for c in data["state"]]
    k = states.index("fault")
    assert k == fr.pre - 1 and set(states[:k]) == {"running"} and set(states[k:]) == {"fault"}
    safe = np.array([v.safe_pressure_bar for v in cfg.boards.valve])
    np.testing.assert_allclose(data["p_cmd"][k:, 0], np.broadcast_to(safe[:, 0], (len(states) - k, 3)))
    np.testing.assert_allclose(data["p_cmd"][k:, 1], np.broadcast_to(safe[:, 1], (len(states) - k, 3)))
    assert np.all(np.diff(data["t"]) > 0)
