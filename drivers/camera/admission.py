"""Admission of decoded depth frames: who sent it, is it new, is it now (docs/security.md, "Depth frames").

A frame that decodes cleanly can still be a lie: another camera's, an exact replay of an earlier frame, a
frame stamped an hour ago or in the future (a forged or broken clock), or one whose depth unit rescales every
pixel. :class:`FrameAdmission` refuses each with a reason, counted like the wire decoder's:

- ``camera_id``: the frame's camera id is not the configured camera's name;
- ``seq_replay``: its sequence number does not exceed the last admitted one — unless the camera driver
  restarted (its sequence starts again at 0): a sequence below :data:`RESTART_MAX_SEQ` is admitted when its
  capture time is newer than the last admitted frame's and no frame was admitted for :data:`RESTART_GAP_S`
  (an exact replay carries an old stamp; an old sequence number with a new stamp is refused);
- ``stamp_old`` / ``stamp_future``: capture time (Unix seconds) older than ``max_age_s`` or more than
  ``max_skew_s`` ahead of this host's clock — replays and clock jumps, including 0 and 1.7e308;
- ``depth_unit``: a depth unit other than the configured one (1 % tolerance).

The identity of the publisher itself is the transport's job (authentication and the ACL's ``cameras``
subject); this is what the controller checks of the frame.
"""

from __future__ import annotations

import math
from collections.abc import MutableMapping

from .wire import DepthFrame

ADMISSION_REASONS = ("camera_id", "seq_replay", "stamp_old", "stamp_future", "depth_unit")
RESTART_GAP_S = 1.0  # a camera driver restart takes longer than this; a replay within it is refused
RESTART_MAX_SEQ = 64  # a restarted driver counts from 0: only sequences below this can be a restart


class FrameAdmission:
    def __init__(self, camera: str, depth_unit_m: float, max_age_s: float, max_skew_s: float,
                 counts: MutableMapping[str, int]) -> None:
        """``counts``: where refusals are counted by reason (the wire decoder's counter, so one place)."""
        self.camera, self.depth_unit_m = camera, depth_unit_m
        self.max_age_s, self.max_skew_s = max_age_s, max_skew_s
        self.counts = counts
        self.last_seq: int | None = None
        self.last_stamp = -math.inf
        self.last_admit_wall = -math.inf
        self.restarts = 0

    def reason(self, frame: DepthFrame, now_wall: float) -> str:
        """'' when ``frame`` is admissible at ``now_wall`` (Unix seconds), else the refusal reason."""
        if frame.camera != self.camera:
            return "camera_id"
        if not abs(frame.depth_unit_m - self.depth_unit_m) <= 0.01 * self.depth_unit_m:
            return "depth_unit"
        age = now_wall - frame.stamp
        if not age <= self.max_age_s:
            return "stamp_old"
        if not age >= -self.max_skew_s:
            return "stamp_future"
        if self.last_seq is not None and frame.seq <= self.last_seq and not (
                frame.seq < RESTART_MAX_SEQ and frame.stamp > self.last_stamp
                and now_wall - self.last_admit_wall >= RESTART_GAP_S):
            return "seq_replay"
        return ""

    def admit(self, frame: DepthFrame, now_wall: float) -> bool:
        """Check ``frame``; admitted ones advance the sequence/stamp state, refused ones are counted."""
        why = self.reason(frame, now_wall)
        if why:
            self.counts[why] = self.counts.get(why, 0) + 1
            return False
        if self.last_seq is not None and frame.seq <= self.last_seq:
            self.restarts += 1
        self.last_seq, self.last_stamp, self.last_admit_wall = frame.seq, frame.stamp, now_wall
        return True
