"""Publishing depth frames over Zenoh: congestion control *drop* and *express*, so a slow subscriber
loses old frames instead of delaying new ones (docs/design.md#zenoh)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .wire import DepthFrame, depth_key, encode_frame


class DepthPublisher:
    def __init__(self, session: Any, robot: str, camera: str, depth_unit_m: float) -> None:
        import zenoh

        self.camera = camera
        self.depth_unit_m = depth_unit_m
        self.key = depth_key(robot, camera)
        self.pub = session.declare_publisher(self.key, congestion_control=zenoh.CongestionControl.DROP,
                                             express=True)
        self.seq = 0

    def publish(self, counts: NDArray[np.uint16], stamp: float | None = None) -> DepthFrame:
        """Publish one frame captured at ``stamp`` (Unix seconds; now when None)."""
        frame = DepthFrame(self.camera, self.seq, time.time() if stamp is None else stamp, self.depth_unit_m, counts)
        self.pub.put(encode_frame(frame))
        self.seq += 1
        return frame

    def close(self) -> None:
        self.pub.undeclare()


def info_key(robot: str, camera: str) -> str:
    """Where a driver that knows more than the frames (a RealSense: exposure, latency, clock offset) says so."""
    return f"softarm/{robot}/camera/{camera}/info"
