"""A trivial :class:`~sim.plant.interface.PlantIO` for protocol tests: pressures follow their setpoints
instantly, joint angles are whatever the test puts in ``q``. No physics, fully deterministic."""

from __future__ import annotations


class FakePlant:
    def __init__(self) -> None:
        self._time = 0.0
        self.q: list[float] = [0.0, 0.0, 0.0]
        self.valves: list[tuple[float, float]] = [(0.0, 0.0)] * 3
        self.commands = 0

    @property
    def time(self) -> float:
        return self._time

    def set_valve_command(self, joint: int, p_ag_bar: float, p_ant_bar: float) -> None:
        self.valves[joint] = (p_ag_bar, p_ant_bar)
        self.commands += 1

    def read_encoders(self) -> tuple[float, float, float]:
        return (self.q[0], self.q[1], self.q[2])

    def read_pressures(self, joint: int) -> tuple[float, float]:
        return self.valves[joint]

    def step(self, dt: float) -> None:
        self._time += dt
