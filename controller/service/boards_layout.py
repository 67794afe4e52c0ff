"""The drivers-level board layout built from the validated config (drivers never see ``Config``)."""

from __future__ import annotations

from controller.config import Config
from drivers.can.layout import BoardLayout, ValveBoardSpec


def layout_from_config(cfg: Config) -> BoardLayout:
    b = cfg.boards
    return BoardLayout(
        valve=tuple(ValveBoardSpec(v.node_id, v.joint, (v.safe_pressure_bar[0], v.safe_pressure_bar[1]),
                                   v.feedback_divider) for v in b.valve),
        encoder_node_id=b.encoder_node_id,
        feedback_timeout_s=b.feedback_timeout_ms / 1000.0,
        heartbeat_period_s=b.heartbeat_period_ms / 1000.0,
        heartbeat_timeout_s=b.heartbeat_timeout_ms / 1000.0,
        watchdog_timeout_s=b.watchdog_timeout_ms / 1000.0,
        can_fd=cfg.bus.fd,
    )
