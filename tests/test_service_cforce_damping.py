"""``control.cforce_damping``: damping along F_R only, dissipative, clamped with F_R, off without F_R."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest

from controller.config import Config
from controller.service.service import ControllerService
from drivers.can import open_bus


@pytest.fixture(autouse=True)
def _shutdown_buses() -> Iterator[None]:
    yield
    for svc in _made:
        svc.link.bus.shutdown()
    _made.clear()


_made: list[ControllerService] = []


def _service(beta: float) -> ControllerService:
    cfg = Config()
    cfg = replace(cfg, control=replace(cfg.control, cforce_damping=beta),
                  cforce=replace(cfg.cforce, max_force_nm=(40.0, 20.0, 8.0)))
    svc = ControllerService(cfg, open_bus("virtual", f"damp-{beta}-{np.random.default_rng().integers(1 << 30)}",
                                          cfg.bus.bitrate))
    _made.append(svc)
    return svc


def _extra(svc: ControllerService, f_r: list[float], qd: list[float]) -> np.ndarray:
    svc.f_r[:] = f_r
    svc.tau[:] = np.asarray(f_r)  # tau_c = 0: tau is F_R alone before the damping
    svc._damp_along_repulsion(np.asarray(qd))
    return svc.tau - np.asarray(f_r)


@pytest.mark.parametrize("seed", range(5))
def test_damping_is_dissipative_and_along_the_repulsion(seed: int) -> None:
    rng = np.random.default_rng(seed)
    svc = _service(5.0)
    w = np.sqrt(np.asarray(svc.cfg.control.kd_nms_per_rad))
    for _ in range(50):
        f_r = rng.uniform(-3.0, 3.0, 3)
        qd = rng.uniform(-2.0, 2.0, 3)
        d = _extra(svc, f_r.tolist(), qd.tolist())
        assert float(qd @ d) <= 1e-12  # never adds energy
        n = f_r / np.linalg.norm(f_r)
        full = -5.0 * w * n * float((w * n) @ qd)
        alpha = float(d @ full) / float(full @ full)  # the scale the clamp and sign rule allowed
        assert -1e-12 <= alpha <= 1.0 + 1e-12 and d == pytest.approx(alpha * full, abs=1e-9)
        small = qd * 1e-3  # slow: nothing to limit, the full term
        assert _extra(svc, f_r.tolist(), small.tolist()) == pytest.approx(-5.0 * w * n * float((w * n) @ small),
                                                                          abs=1e-12)


def test_no_repulsion_no_damping_and_off_by_default() -> None:
    svc = _service(5.0)
    assert np.all(_extra(svc, [0.0, 0.0, 0.0], [1.0, -1.0, 0.5]) == 0.0)
    assert np.all(_extra(svc, [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]) == 0.0)  # moving across F_R: not damped
    assert _service(0.0)._damp_w is None  # the default: not even computed


def test_damping_brakes_within_the_clamp_and_never_pulls_inwards() -> None:
    svc = _service(50.0)
    d = _extra(svc, [39.0, 0.0, 0.0], [-3.0, 0.0, 0.0])  # approaching fast along -F_R: brake, but clamped
    assert 39.0 + d[0] == pytest.approx(40.0)
    d = _extra(svc, [39.0, 0.0, 0.0], [3.0, 0.0, 0.0])  # bouncing away: the damping cancels F_R at most
    assert 39.0 + d[0] == pytest.approx(0.0)
    f_r, qd = np.array([30.0, -15.0, 2.0]), np.array([2.0, -1.0, 0.3])
    d = _extra(svc, f_r.tolist(), qd.tolist())
    total = f_r + d
    assert np.all(np.abs(total) <= np.array([40.0, 20.0, 8.0]) + 1e-9) and np.all(total * f_r >= -1e-9)
    assert float(qd @ d) < 0.0  # scaled, not cut per joint: still dissipative
