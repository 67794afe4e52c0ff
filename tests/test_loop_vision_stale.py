"""Camera frames stop (issue 7): the service falls back (F_R = 0, V-VST, slower reference) and recovers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from controller.config import load_config
from controller.perception.cobstacle import CObstacleSnapshot, grid_axes
from controller.perception.vision import StaleAfter
from controller.service.telemetry import decode, encode_state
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


def test_frames_stop_fallback_and_recovery() -> None:
    cfg = load_config()
    cfg = replace(cfg, cforce=replace(cfg.cforce, method="rs", ks=0.05, radius_rad=0.35))
    cam = FakeCamera()
    src = StaleAfter(cam, cfg.perception.stale_after_ms * 1e-3)
    r = LockstepRunner(cfg, record_s=8.0, perception=src)
    svc = r.service
    log: list[tuple[float, bool, float, float, str]] = []
    r.hooks.append(cam.hook)
    r.hooks.append(lambda t: log.append((t, svc.vision_stale, float(np.max(np.abs(svc.trajectory.qd_ref)
                                                                            / svc._vmax0)),
                                         float(np.max(np.abs(svc.f_r))), svc.active_policy.name)))
    try:
        r.start()
        assert not svc.vision_stale
        target = np.array([0.8, -0.8, 0.0])
        svc.move_to(target)
        r.run(0.3)
        assert np.max(np.abs(svc.f_r)) > 0.0  # the slab acts on joint 3
        cam.on = False
        t_off = r.t
        r.run(0.9)
        cam.on = True
        t_on = r.t
        r.run(3.0)
        t = np.array([x[0] for x in log])
        stale = np.array([x[1] for x in log])
        speed = np.array([x[2] for x in log])
        fr = np.array([x[3] for x in log])
        entered = t[np.argmax(stale)]
        assert stale.any() and t_off < entered <= t_off + cfg.perception.stale_after_ms * 1e-3 + 0.01
        during = stale & (t > entered + 0.01)
        assert np.all(fr[during] == 0.0)
        assert np.max(speed[during]) <= cfg.perception.stale_speed_scale + 1e-9
        assert {x[4] for x, s in zip(log, during, strict=True) if s} == {"v_vst"}
        assert not stale[t > t_on + 2 * cam.period].any()  # recovered with the first frames
        assert np.max(speed[t < entered]) > 0.9  # full speed before (sanity of the speed probe)
        assert svc.active_policy.name == "max" and svc.speed_scale == 1.0
        assert [e[1] for e in svc.vision_events] == [True, False]
        assert np.max(np.abs(svc.estimator.q - target)) < 0.05  # the move still completes
        doc = decode(encode_state(svc.telemetry.drain()[-1]))
        assert doc["vision_stale"] is False and doc["occupied_cells"] == int(cam.occ.sum())
        assert doc["speed_scale"] == 1.0 and "min_distance_m" in doc
        assert svc.status()["vision"]["events"][0]["stale"] is True
    finally:
        r.close()
