"""Lock-step runner: controller service, simulated boards and plant in one process on simulated time.

One step = ``service.cycle(t)`` (poll feedback, control, send setpoints + SYNC) → ``boards.process(t)``
(apply setpoints, answer the SYNC with the plant sampled at t) → ``plant.step(period)``. The controller
thus sees feedback one period old, as on the real bus, and everything is deterministic. ``paced=True``
runs the same steps on wall-clock deadlines (the loop driver with a real clock): simulated time still
advances exactly one period per cycle, so the physics stays reproducible while lateness and compute are
real (the demo uses this).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.config import Config
from controller.service.boards_layout import layout_from_config
from controller.service.clock import WallClock
from controller.service.loop import FixedRateLoop
from controller.service.rt import prepare_thread, restore_thread
from controller.service.service import ControllerService, CycleRecorder
from controller.service.supervisor import State
from drivers.can import open_bus
from sim.boards import SimBoards
from sim.plant.arm import SoftArmPlant

FloatArray = NDArray[np.float64]
_ids = itertools.count()


@dataclass
class TargetResult:
    q_target: list[float]
    q_start: list[float]
    reached: bool
    final_error_rad: float
    overshoot_pct: float
    settling_time_s: float | None
    duration_s: float
    max_error_rad: float
    t_cmd_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"q_target": [round(x, 4) for x in self.q_target], "q_start": [round(x, 4) for x in self.q_start],
                "reached": self.reached, "final_error_rad": round(self.final_error_rad, 5),
                "overshoot_pct": round(self.overshoot_pct, 2),
                "settling_time_s": None if self.settling_time_s is None else round(self.settling_time_s, 3),
                "duration_s": round(self.duration_s, 3), "t_cmd_s": round(self.t_cmd_s, 3)}


def evaluate_segment(t: FloatArray, q: FloatArray, q_start: FloatArray, q_target: FloatArray, tol: float,
                     t_cmd: float) -> TargetResult:
    """Overshoot (% of the largest joint's travel past its target), settling (error within tol for good)."""
    err = np.max(np.abs(q - q_target), axis=1)
    delta = q_target - q_start
    over = 0.0
    for j in range(q.shape[1]):
        if abs(delta[j]) < 0.05:
            continue
        past = np.max((q[:, j] - q_target[j]) * np.sign(delta[j]))
        over = max(over, 100.0 * max(0.0, float(past)) / abs(delta[j]))
    outside = np.nonzero(err > tol)[0]
    if outside.size == 0:
        settle: float | None = 0.0
    elif outside[-1] + 1 < len(t):
        settle = float(t[outside[-1] + 1] - t_cmd)
    else:
        settle = None
    final = float(err[-1])
    return TargetResult(q_target.tolist(), q_start.tolist(), final < tol, final, over, settle,
                        float(t[-1] - t_cmd), float(np.max(err)), t_cmd)


class LockstepRunner:
    def __init__(self, cfg: Config, *, q0: ArrayLike | None = None, rate_hz: float | None = None,
                 record_s: float = 120.0, plant: SoftArmPlant | None = None, **service_kw: Any) -> None:
        self.cfg = cfg
        rate = float(rate_hz or cfg.loop.rate_hz)
        self.period = 1.0 / rate
        channel = f"lockstep-{next(_ids)}-{time.monotonic_ns()}"
        self.ctl_bus = open_bus("virtual", channel, cfg.bus.bitrate)
        self.board_bus = open_bus("virtual", channel, cfg.bus.bitrate)
        self.plant = plant if plant is not None else SoftArmPlant(cfg, q0=q0)
        self.boards = SimBoards(self.board_bus, self.plant, layout_from_config(cfg))
        self.recorder = CycleRecorder(int(record_s * rate) + 1)
        self.service = ControllerService(cfg, self.ctl_bus, rate_hz=rate, recorder=self.recorder, **service_kw)
        self.t = 0.0
        self.steps = 0
        self.hooks: list[Callable[[float], None]] = []  # called before each step (fault injection)
        self.controller_compute = np.zeros(1 << 16)

    def step(self) -> None:
        now = self.steps * self.period
        self.t = now
        for h in self.hooks:
            h(now)
        c0 = time.perf_counter()
        self.service.cycle(now)
        self.controller_compute[self.steps % self.controller_compute.size] = time.perf_counter() - c0
        self.boards.process(now)
        self.plant.step(self.period)
        self.steps += 1

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.period))):
            self.step()

    def run_until(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        end = self.steps + int(round(timeout_s / self.period))
        while self.steps < end:
            self.step()
            if pred():
                return True
        return False

    def wait_state(self, state: State, timeout_s: float = 2.0) -> bool:
        return self.run_until(lambda: self.service.supervisor.state == state, timeout_s)

    def start(self, timeout_s: float = 2.0) -> None:
        """Boot until the supervisor is ready (boards started, feedback fresh)."""
        if not self.wait_state(State.READY, timeout_s):
            raise RuntimeError(f"boards not ready after {timeout_s} s: {self.service.supervisor.reason}")

    def move(self, q_target: ArrayLike, hold_s: float = 1.5, timeout_s: float = 10.0,
             tol: float | None = None) -> TargetResult:
        """Command a move, run until the reference has arrived + ``hold_s``, and evaluate the segment."""
        tol = self.cfg.control.target_tolerance_rad if tol is None else tol
        qt = np.asarray(q_target, dtype=float)
        i0 = self.recorder.n
        t_cmd = self.steps * self.period
        q_start = self.service.estimator.q.copy()
        self.service.move_to(qt)
        self.step()
        dur = self.service.trajectory.duration
        self.run(min(timeout_s, dur + hold_s))
        rec = self.recorder
        t, q = rec.series("t")[i0:], rec.series("q")[i0:]
        return evaluate_segment(t, q, q_start, qt, tol, t_cmd)

    # -------------------------------------------------------------- wall-clock pacing (demo)
    def run_paced(self, seconds: float, spin_us: float | None = None,
                  on_cycle: Callable[[], None] | None = None, rt: bool = False) -> FixedRateLoop:
        """Steps on wall-clock deadlines for ``seconds``; the service's stats get the real lateness."""
        spin = (self.cfg.loop.spin_us if spin_us is None else spin_us) * 1e-6

        def body(_now: float) -> None:
            self.step()
            if on_cycle is not None:
                on_cycle()

        loop = FixedRateLoop(body, WallClock(spin), 1.0 / self.period, self.service.stats)
        if rt:
            prepare_thread(self.cfg.loop.rt_priority, self.cfg.loop.lock_memory, quiet=True)
        try:
            loop.run(duration=seconds)
        finally:
            if rt:
                restore_thread()
        return loop

    def close(self) -> None:
        for b in (self.ctl_bus, self.board_bus):
            b.shutdown()


def sim_stats(runner: LockstepRunner) -> dict[str, float]:
    n = min(runner.steps, runner.controller_compute.size)
    c = runner.controller_compute[:n] * 1e6
    return {"p50": round(float(np.percentile(c, 50)), 2) if n else math.nan,
            "p99": round(float(np.percentile(c, 99)), 2) if n else math.nan}
