"""Real-time loop and free-motion control settings (docs/design.md#real-time-loop)."""

from __future__ import annotations

from dataclasses import dataclass

from controller.config.schema import spec


@dataclass(frozen=True)
class LoopConfig:
    rate_hz: float = spec(500.0, lo=50.0, hi=2000.0, unit="Hz")
    spin_us: float = spec(200.0, lo=0.0, hi=2000.0, unit="us", doc="busy-wait this long before each deadline")
    rt_priority: int = spec(80, lo=0, hi=99, doc="SCHED_FIFO priority; 0 keeps the default scheduler")
    lock_memory: bool = spec(True, doc="mlockall when permitted")
    overrun_fault_count: int = spec(50, lo=1, hi=100000, doc="consecutive overrun cycles before a fault")
    cpu_affinity: tuple[int, ...] = spec([], lo=0, hi=4095,
                                         doc="CPUs the loop thread is pinned to (e.g. an isolcpus core); [] = any")
    degrade_overruns: int = spec(5, lo=1, hi=100000,
                                 doc="this many overruns within degrade_window_s: the loop is degraded (slower "
                                     "reference) instead of faulting")
    degrade_window_s: float = spec(1.0, lo=0.01, hi=60.0, unit="s", doc="overrun window of the degraded mode")
    degrade_speed_scale: float = spec(0.5, lo=0.05, hi=1.0,
                                      doc="loop degraded: the reference's joint speed limits times this")


@dataclass(frozen=True)
class ControlConfig:
    """Arimoto PD + gravity compensation and the point-to-point reference generator."""

    # tuned in lock-step on the simulated plant at MAX stiffness (docs/control.md): < 1 % overshoot
    kp_nm_per_rad: tuple[float, ...] = spec([60.0, 30.0, 10.0], lo=0.0, hi=1000.0, length=3)
    kd_nms_per_rad: tuple[float, ...] = spec([6.0, 2.4, 0.6], lo=0.0, hi=100.0, length=3)
    max_velocity_radps: tuple[float, ...] = spec([1.0, 1.2, 1.5], lo=0.01, hi=20.0, length=3)
    max_accel_radps2: tuple[float, ...] = spec([4.0, 5.0, 6.0], lo=0.01, hi=200.0, length=3)
    velocity_filter_hz: float = spec(40.0, lo=1.0, hi=500.0, unit="Hz")
    target_tolerance_rad: float = spec(0.02, lo=0.001, hi=0.5, unit="rad")
    stall_timeout_s: float = spec(2.0, lo=0.1, hi=60.0, unit="s",
                                  doc="no progress toward the target for this long while F_R != 0: 'stalled'")
    # the two C-Force companions default to the values the hand experiments measured (docs/safety.md
    # "Shipped defaults"); the paper had neither (0: sim/experiments/paper.py)
    cforce_leash_rad: float = spec(0.15, lo=0.0, hi=2.0, unit="rad",
                                   doc="while F_R != 0 the PD error q_ref - q is scaled down to at most this "
                                       "(0 = off, the paper): the attractor stays within what F_R can hold")
    cforce_damping: float = spec(5.0, lo=0.0, hi=100.0,
                                 doc="while F_R != 0, extra damping along F_R in units of Kd (0 = off, the paper): "
                                     "-beta Kd^1/2 n n^T Kd^1/2 qd, so the arm does not bounce off the field")
    motion_check_s: float = spec(0.2, lo=0.0, hi=10.0, unit="s",
                                 doc="a joint driven >= motion_check_error_rad from its reference with F_R = 0 "
                                     "that moves < motion_check_rad for this long faults: stuck encoder or "
                                     "blocked joint (0 = off)")
    motion_check_error_rad: float = spec(0.05, lo=0.001, hi=1.0, unit="rad")
    motion_check_rad: float = spec(3e-4, lo=1e-6, hi=0.1, unit="rad",
                                   doc="what counts as motion: above encoder noise (3 counts of a 16-bit encoder)")
    hold_on_saturation: bool = spec(True, doc="while F_R is at its clamp (or the arm makes no progress against "
                                              "a near body) the reference holds instead of pulling the arm in")
    hold_no_progress_s: float = spec(0.5, lo=0.05, hi=60.0, unit="s",
                                     doc="no progress this long with F_R != 0 holds the reference")
    hold_resume_s: float = spec(0.3, lo=0.0, hi=60.0, unit="s",
                                doc="a saturation hold resumes after F_R has stayed below half its clamp this long")
    hold_yield_rad: float = spec(0.03, lo=0.001, hi=0.5, unit="rad",
                                 doc="while held, the hold point follows the arm when it is pushed further than "
                                     "this from it: the PD never pulls the arm back into a body")
    stall_progress_rad: float = spec(0.01, lo=1e-4, hi=0.5, unit="rad",
                                     doc="the distance to the target must shrink by this much to count as progress")
