"""Simulated SoftArm boards on CAN (config/softarm.dbc), backed by a :class:`~sim.plant.interface.PlantIO`."""

from sim.boards.board import BOARD_COUNTERS, BoardFaults, SimBoards

__all__ = ["BOARD_COUNTERS", "BoardFaults", "SimBoards"]
