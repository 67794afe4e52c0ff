"""Which boards are on the bus and their timing: the drivers-level view of the ``boards`` config.

Drivers must not import the controller, so the controller (``controller.service.boards_layout.layout_from_config``)
or a test builds this plain dataclass and hands it to :class:`~drivers.can.link.BoardLink` and the
simulated boards.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class ValveBoardSpec:
    """One valve/pressure board: node id, the joint whose agonist/antagonist pair it drives, safe pressures."""

    node_id: int
    joint: int
    safe_pressure_bar: tuple[float, float] = (1.5, 1.5)
    feedback_divider: int = 1


@dataclass(frozen=True)
class BoardLayout:
    valve: tuple[ValveBoardSpec, ...] = field(
        default_factory=lambda: (ValveBoardSpec(1, 0), ValveBoardSpec(2, 1), ValveBoardSpec(3, 2)))
    encoder_node_id: int = 10
    feedback_timeout_s: float = 0.020
    heartbeat_period_s: float = 0.100
    heartbeat_timeout_s: float = 0.350
    watchdog_timeout_s: float = 0.050
    can_fd: bool = False  # the cyclic frames (valve commands, feedback) as CAN FD with bit-rate switch

    def __post_init__(self) -> None:
        ids = [v.node_id for v in self.valve] + [self.encoder_node_id]
        if len(set(ids)) != len(ids) or not all(1 <= i <= 127 for i in ids):
            raise ValueError(f"node ids {ids}: must be distinct and in 1..127")
        if sorted(v.joint for v in self.valve) != list(range(len(self.valve))):
            raise ValueError("each joint needs exactly one valve board")

    @property
    def n_joints(self) -> int:
        return len(self.valve)

    @property
    def valve_by_joint(self) -> tuple[ValveBoardSpec, ...]:
        return tuple(sorted(self.valve, key=lambda v: v.joint))

    @property
    def node_ids(self) -> tuple[int, ...]:
        return tuple(v.node_id for v in self.valve_by_joint) + (self.encoder_node_id,)
