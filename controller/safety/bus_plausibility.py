"""Plausibility of the boards' feedback: values a valid frame can carry that physics cannot produce.

The fieldbus checks (CRC-8, rolling counter, length, timeouts in ``drivers.can.link``) prove a frame came
intact from a board that is alive; they say nothing about whether its value can be true. Three checks on
every *new* reading, each a fault reason for the supervisor (docs/faults.md, "Plausibility on the bus"):

- **encoder step**: between two encoder frames joint j moved at most ``max_speed_radps[j] · dt + margin``,
  ``dt`` the time between their sampling instants (the SYNCs they answer; arrival times for readings that do
  not carry them), at least one loop period. The limit is the joint's physical speed
  (``robot.max_joint_speed_radps``: no muscle, fall or hit moves the joint faster), so a +1 rad step that
  stays inside the joint limits is refused in the cycle it arrives instead of being believed.
- **pressure out of sensor range**: a reading outside ``pressure.sensor_range_bar`` (a gauge sensor cannot
  read -3 bar; 6.5 bar is beyond what the supply can give and the sensor can read).
- **sensor-fault bit**: a board that reports its own sensor fault (the status bit of the feedback frames).

Readings are passed in duck-typed (``q``/``p_ag_bar``/``p_ant_bar``, ``rx_time``, ``status``) so this room
needs nothing of the drivers.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from typing import Any

#: every fault kind this check counts (``BusPlausibility.faults``)
KINDS = ("encoder_step", "pressure_range", "sensor_fault_bit", "non_finite")


class BusPlausibility:
    def __init__(self, max_speed_radps: Sequence[float], period_s: float, pressure_range_bar: tuple[float, float],
                 sensor_fault_bit: int, margin_rad: float = 2e-3) -> None:
        self.vmax = [float(v) for v in max_speed_radps]
        self.period = float(period_s)
        self.p_lo, self.p_hi = float(pressure_range_bar[0]), float(pressure_range_bar[1])
        self.bit = int(sensor_fault_bit)
        self.margin = float(margin_rad)
        n = len(self.vmax)
        self._q_last: list[float] | None = None
        self._q_t = -math.inf
        self._q_ts = math.nan
        self._p_t: list[float] = []
        self.peak_speed_radps = [0.0] * n
        """the fastest joint speed seen between consecutive encoder frames (for docs/faults.md and tuning)"""
        self.faults: Counter[str] = Counter()

    def encoder(self, reading: Any) -> str:
        """The reason a new encoder reading is implausible ('' if it is plausible or not new)."""
        if reading is None or reading.rx_time == self._q_t:
            return ""
        q = reading.q
        if reading.status & self.bit:
            self._q_last, self._q_t, self._q_ts = list(q), reading.rx_time, getattr(reading, "sample_time", math.nan)
            return self._count("sensor_fault_bit", "encoder board reports a sensor fault (status bit)")
        # the sampling instants when the reading carries them (the SYNC it answers), else the arrival times
        ts = getattr(reading, "sample_time", math.nan)
        last, last_ts = self._q_last, self._q_ts
        dt = ts - last_ts if math.isfinite(ts) and math.isfinite(last_ts) else reading.rx_time - self._q_t
        self._q_last, self._q_t, self._q_ts = list(q), reading.rx_time, ts
        if last is None:
            return ""
        dt = max(dt, self.period)
        for j, (x, x0, v) in enumerate(zip(q, last, self.vmax, strict=False)):
            dq = abs(x - x0)
            if math.isnan(dq):
                return self._count("non_finite", f"joint {j + 1} encoder reads NaN")
            s = dq / dt
            if s > self.peak_speed_radps[j]:
                self.peak_speed_radps[j] = s
            bound = v * dt + self.margin
            if dq > bound:
                return self._count("encoder_step", (
                    f"joint {j + 1} encoder jumped {x - x0:+.3f} rad in {dt * 1e3:.1f} ms (physical limit "
                    f"{v:g} rad/s allows {bound:.3f} rad): implausible encoder"))
        return ""

    def pressure(self, joint: int, reading: Any) -> str:
        """The reason a new pressure reading of ``joint`` is implausible ('' if plausible or not new)."""
        if reading is None:
            return ""
        while len(self._p_t) <= joint:
            self._p_t.append(-math.inf)
        if reading.rx_time == self._p_t[joint]:
            return ""
        self._p_t[joint] = reading.rx_time
        if reading.status & self.bit:
            return self._count("sensor_fault_bit", f"valve board of joint {joint + 1} reports a sensor fault "
                                                   "(status bit)")
        for side, p in (("agonist", reading.p_ag_bar), ("antagonist", reading.p_ant_bar)):
            if not self.p_lo <= p <= self.p_hi:
                return self._count("pressure_range", (
                    f"joint {joint + 1} {side} pressure reads {p:+.2f} bar, outside the sensor range "
                    f"[{self.p_lo:g}, {self.p_hi:g}] bar"))
        return ""

    def update(self, encoder: Any, pressures: Sequence[Any]) -> str:
        """All checks on this cycle's newest readings: the first reason, or ''."""
        why = self.encoder(encoder)
        for j, pr in enumerate(pressures):
            w = self.pressure(j, pr)
            if w and not why:
                why = w
        return why

    def _count(self, kind: str, reason: str) -> str:
        self.faults[kind] += 1
        return reason
