"""What the simulated boards need from a plant: valves in, sensors out, time steps (simulated time)."""

from __future__ import annotations

from typing import Protocol


class PlantIO(Protocol):
    @property
    def time(self) -> float:
        """Simulated time (s) since the plant was created."""
        ...

    def set_valve_command(self, joint: int, p_ag_bar: float, p_ant_bar: float) -> None:
        """New pressure setpoints for the agonist/antagonist valves of ``joint`` (0-based)."""
        ...

    def read_encoders(self) -> tuple[float, float, float]:
        """Quantised joint angles (rad), with any injected sensor fault applied."""
        ...

    def read_pressures(self, joint: int) -> tuple[float, float]:
        """Measured agonist/antagonist pressures (bar) of ``joint``, with noise and injected faults."""
        ...

    def step(self, dt: float) -> None:
        """Advance the physics by ``dt`` seconds (internally in substeps at the physics rate)."""
        ...
