"""Camera frames stop (issues 7, 20): the service keeps the last map, holds the reference, and recovers."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from controller.config import Config
from controller.perception.cobstacle import CObstacleSnapshot, grid_axes
from controller.perception.vision import StaleAfter
from controller.service.commands import Command
from controller.service.service import ControllerService
from controller.service.telemetry import decode, encode_state
from sim.experiments.paper import paper_config
from sim.runners.lockstep import LockstepRunner


class FakeCamera:
    """A fresh snapshot (an obstacle slab at q3 in (0.3, 0.5)) every frame period while ``on``."""

    def __init__(self, period: float = 1 / 30) -> None:
        self.axes = grid_axes([1.0, 1.0, 1.0], 16)
        self.occ = np.zeros((16, 16, 16), dtype=bool)
        self.occ[:, :, (self.axes[2] > 0.3) & (self.axes[2] < 0.5)] = True
        self.period, self.on, self.seq, self.next = period, True, 0, 0.0
        self.snap: CObstacleSnapshot | None = None

    def hook(self, now: float) -> None:
        if self.on and now >= self.next:
            self.seq += 1
            self.snap = CObstacleSnapshot(self.occ, self.axes, stamp=now, seq=self.seq,
                                          stats={"occupied_cells": float(self.occ.sum()), "occluded_cells": 0.0})
            self.next = now + self.period

    def latest(self) -> CObstacleSnapshot | None:
        return self.snap


@dataclass
class Run:
    cfg: Config
    cam: FakeCamera
    svc: ControllerService
    t: np.ndarray        # per cycle
    stale: np.ndarray
    q: np.ndarray
    fr: np.ndarray       # max |F_R|
    pt: np.ndarray       # max P_t (bar)
    policy: list[str]
    mode: list[str]
    hold: list[str]
    t_off: float
    t_on: float
    blind_doc: dict[str, Any]
    blind_status: dict[str, Any]
    blind_reason: str
    end_doc: dict[str, Any]


TARGET = np.array([0.8, -0.8, 0.0])


def _run(release: bool) -> Run:
    cfg = paper_config()  # the paper's field, PD and MAX (sim/experiments/paper.py)
    cfg = replace(cfg, cforce=replace(cfg.cforce, method="rs", ks=0.05, radius_rad=0.35),
                  # the slab sits at the edge of F_R's radius: grown right up to the arm it keeps acting
                  # (the default stops the growth 0.1 m short, which here is no growth at all)
                  perception=replace(cfg.perception, fallback_growth_clear_m=0.0))
    cam = FakeCamera()
    src = StaleAfter(cam, cfg.perception.stale_after_ms * 1e-3)
    r = LockstepRunner(cfg, record_s=8.0, perception=src)
    svc = r.service
    log: list[tuple[Any, ...]] = []
    r.hooks.append(cam.hook)
    r.hooks.append(lambda t: log.append((t, svc.vision_stale, svc.estimator.q.copy(), float(np.max(np.abs(svc.f_r))),
                                         float(np.max(svc.pt)), svc.active_policy.name, svc.fallback.mode,
                                         svc.hold.reason)))
    try:
        r.start()
        svc.move_to(TARGET)
        r.run(0.3)
        assert not svc.vision_stale
        assert np.max(np.abs(svc.f_r)) > 0.0  # the slab acts on joint 3
        cam.on = False
        t_off = r.t
        r.run(0.5)
        blind_doc = decode(encode_state(svc.telemetry.drain()[-1]))
        blind_status, blind_reason = svc.status(), svc.supervisor.reason
        if release:
            svc.submit(Command("release"))
        r.run(0.6)
        cam.on = True
        t_on = r.t
        r.run(3.0)
        end_doc = decode(encode_state(svc.telemetry.drain()[-1]))
    finally:
        r.close()
    return Run(cfg, cam, svc, np.array([x[0] for x in log]), np.array([x[1] for x in log]),
               np.array([x[2] for x in log]), np.array([x[3] for x in log]), np.array([x[4] for x in log]),
               [x[5] for x in log], [x[6] for x in log], [x[7] for x in log], t_off, t_on, blind_doc,
               blind_status, blind_reason, end_doc)


def _during(o: Run) -> tuple[float, np.ndarray]:
    lost = o.stale & (o.t > o.t_off)  # (the source is stale at start-up too, before the first frame)
    entered = float(o.t[np.argmax(lost)])
    return entered, lost & (o.t > entered + 0.01)


def test_frames_stop_hold_on_the_remembered_map_and_recover() -> None:
    """Frames stop mid-move: stale within the bound; F_R from the grown last map (not 0); the reference held
    (protective stop), stiffness at fallback_stiffness_pct, never V-VST's maximum; frames return -> resumed."""
    o = _run(release=False)
    entered, during = _during(o)
    assert o.stale.any() and o.t_off < entered <= o.t_off + o.cfg.perception.stale_after_ms * 1e-3 + 0.01
    first = np.flatnonzero(during)[:50]
    assert np.all(o.fr[first] > 0.0)  # the remembered slab still repels (it may push the arm out of its reach)
    assert {m for m, s in zip(o.mode, during, strict=True) if s} == {"hold"}
    assert {h for h, s in zip(o.hold, during, strict=True) if s} == {"vision_lost"}
    assert {p for p, s in zip(o.policy, during, strict=True) if s} == {"fallback_low"}
    assert np.allclose(o.pt[during], o.cfg.perception.fallback_stiffness_pct * o.cfg.pressure.pt_max_bar / 100.0)
    # protective stop: the task motion (q1, q2) stops; q3 moves only away from the slab (q3 > 0.3)
    qd = o.q[during]
    assert np.max(np.abs(qd[:, :2] - qd[0, :2])) < 0.12  # (measured 0.075: P_t drop + the field's edge)
    assert np.max(qd[:, 2]) <= qd[0, 2] + 0.01
    moved_before = np.max(np.abs(o.q[np.argmax(during)] - o.q[0]))
    assert moved_before > 0.15  # it was moving (sanity)
    assert "vision lost" in o.blind_reason
    assert o.blind_doc["fallback"] == "hold" and o.blind_doc["hold"] == "vision_lost"
    assert o.blind_doc["fallback_growth_m"] > 0.0 and o.blind_doc["vision_stale"] is True
    assert o.blind_status["vision"]["fallback"] == "hold" and o.blind_status["hold"]["reason"] == "vision_lost"
    after = o.t > o.t_on + 2 * o.cam.period
    assert not o.stale[after].any()  # recovered with the first frames
    assert {m for m, s in zip(o.mode, after, strict=True) if s} == {""}
    assert o.svc.active_policy.name == "max" and o.svc.speed_scale == 1.0
    assert [e[1] for e in o.svc.vision_events] == [True, False]
    assert o.svc.vision_lost_count == 1 and o.svc.status()["vision"]["lost_count"] == 1
    assert np.max(np.abs(o.svc.estimator.q - TARGET)) < 0.05  # the move still completes
    assert o.end_doc["fallback"] is None and o.end_doc["hold"] is None
    assert o.end_doc["occupied_cells"] == int(o.cam.occ.sum())


def test_the_wait_for_the_first_frame_is_no_vision_loss() -> None:
    """Before the first frame the source is stale too (the arm waits for vision), but that is the start-up,
    not a loss: status vision.lost_count counts only the losses once frames came (the demo report names it)."""
    cfg = paper_config()
    cam = FakeCamera()
    cam.on = False
    r = LockstepRunner(cfg, record_s=3.0, perception=StaleAfter(cam, cfg.perception.stale_after_ms * 1e-3))
    r.hooks.append(cam.hook)
    svc = r.service
    try:
        r.start()
        r.run(0.4)
        assert svc.vision_stale and svc.vision_lost_count == 0  # waiting for the first frame
        cam.on = True
        r.run(0.3)
        assert not svc.vision_stale and svc.vision_lost_count == 0
        cam.on = False
        r.run(0.5)
        assert svc.vision_stale and svc.vision_lost_count == 1  # a loss
        cam.on = True
        r.run(0.3)
        assert [e[1] for e in svc.vision_events] == [True, False, True, False]
        assert svc.status()["vision"]["lost_count"] == 1
    finally:
        r.close()


def test_release_moves_the_blind_arm_on_at_reduced_speed() -> None:
    o = _run(release=True)
    _entered, during = _during(o)
    released = [m == "released" for m in o.mode]
    assert any(released) and all(s for s, r in zip(o.stale, released, strict=True) if r)
    idx = np.flatnonzero(released)
    q = o.q[idx]
    assert np.max(np.abs(q[-1] - q[0])) > 0.1  # it moved on after the release
    assert "released by the operator" in " ".join(r for _t, _s, r in o.svc.supervisor.transitions)
    assert np.max(np.abs(o.svc.estimator.q - TARGET)) < 0.05
    assert o.svc.fallback.mode == ""
    assert during.any()
