"""A loop that overruns often slows the reference instead of faulting, and returns to full speed once it
keeps time; the CPU pinning of the loop thread is applied or refused with a reason."""

from __future__ import annotations

import os

import numpy as np
import pytest

from controller.config import load_config
from controller.service.degrade import LoopDegrade
from controller.service.rt import pin_cpus
from controller.service.supervisor import State
from sim.runners.lockstep import LockstepRunner


def test_degrades_on_a_burst_and_recovers_after_a_quiet_window() -> None:
    d = LoopDegrade(overruns=3, window_s=1.0)
    assert not d.update(0.0, 0) and not d.degraded
    assert not d.update(0.1, 2)            # two overruns: not yet
    assert d.update(0.2, 3) and d.degraded  # the third within the window
    assert not d.update(0.9, 3)            # still within a window of the last one
    assert d.update(1.25, 3) and not d.degraded and d.episodes == 1
    assert not d.update(5.0, 4) and not d.update(9.0, 5)  # sparse overruns never degrade
    assert not d.degraded


def test_service_slows_the_reference_while_degraded_and_never_faults_for_it() -> None:
    cfg = load_config()
    r = LockstepRunner(cfg, record_s=2.0)
    try:
        r.start()
        svc = r.service
        svc.move_to((0.6, 0.4, 0.2))
        r.run(0.1)
        vmax0 = svc.trajectory.vmax.copy()
        svc.stats.overruns += cfg.loop.degrade_overruns  # a burst of late cycles, as the loop counts them
        r.run(0.05)
        assert svc.degrade.degraded and svc.supervisor.state == State.RUNNING
        np.testing.assert_allclose(svc.trajectory.vmax, vmax0 * cfg.loop.degrade_speed_scale)
        assert svc.status()["loop"]["degraded"] is True
        r.run(cfg.loop.degrade_window_s + 0.1)
        assert not svc.degrade.degraded
        np.testing.assert_allclose(svc.trajectory.vmax, vmax0)
        assert svc.supervisor.state == State.RUNNING
    finally:
        r.close()


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity on this platform")
def test_pinning_applies_or_says_why() -> None:
    before = os.sched_getaffinity(0)
    try:
        cpu = min(before)
        cpus, why = pin_cpus((cpu,))
        assert cpus == [cpu] and why == ""
        cpus, why = pin_cpus((4000,))  # no such CPU
        assert "refused" in why and cpus == [cpu]
    finally:
        os.sched_setaffinity(0, before)
