"""MotionCheck: a driven joint that does not move faults after the window; motion, a small error or an
acting C-Force restart or clear it."""

from __future__ import annotations

from controller.safety.plausibility import MotionCheck


def _run(mc: MotionCheck, steps: int, dt: float, q: list[float], e: list[float], t0: float = 0.0,
         exempt: bool = False) -> tuple[str, float]:
    t = t0
    for _ in range(steps):
        why = mc.update(t, q, e, exempt)
        if why:
            return why, t
        t += dt
    return "", t


def test_frozen_driven_joint_faults_after_the_window() -> None:
    mc = MotionCheck(3, 0.2, 0.05, 3e-4)
    why, t = _run(mc, 200, 0.002, [0.1, 0.2, 0.3], [0.0, 0.3, 0.0])
    assert why.startswith("joint 2 did not move") and 0.2 <= t <= 0.21


def test_motion_small_error_or_cforce_keep_it_quiet() -> None:
    mc = MotionCheck(1, 0.2, 0.05, 3e-4)
    t = 0.0
    for k in range(500):  # moving 1 mrad per cycle while far from the reference: fine
        assert mc.update(t, [0.001 * k], [0.3], False) == ""
        t += 0.002
    assert _run(mc, 500, 0.002, [0.5], [0.01], t)[0] == ""  # holding near the reference
    assert _run(mc, 500, 0.002, [0.5], [0.3], t, exempt=True)[0] == ""  # a C-Force holds it off
    why, _ = _run(mc, 500, 0.002, [0.5], [0.3], t)  # the same without a C-Force: implausible
    assert "stuck encoder or blocked joint" in why


def test_jitter_below_the_motion_threshold_is_not_motion() -> None:
    mc = MotionCheck(1, 0.2, 0.05, 3e-4)
    t, why = 0.0, ""
    for k in range(200):
        why = why or mc.update(t, [0.5 + (1e-4 if k % 2 else 0.0)], [0.2], False)
        t += 0.002
    assert why


def test_window_zero_disables() -> None:
    assert not MotionCheck(3, 0.0, 0.05, 3e-4).enabled
