"""Depth perception: arm depth maps, C-obstacle update from depth frames (paper §II, docs/perception.md).

Public API (import the modules; this package imports nothing heavy itself):
- ``cobstacle.CObstacleSnapshot``: what perception hands the loop (and the C-space simulator fakes).
- ``vision.PreparingWorker``: the service's side, snapshots already prepared for the C-Force.
- ``worker.PerceptionWorker``: Zenoh depth frames in, newest ``CObstacleSnapshot`` out (start/stop/latest/stats).
- ``mapper.CObstacleMapper``: one frame + q -> snapshot, synchronously (lock-step use, benchmarks).
- ``precompute.load_or_build`` / ``build_index``: the cached per-link arm depth index.
- ``camera_model.PinholeCamera``, ``arm_depth.render_arm``: the camera geometry and arm renderer.
- ``picture``: the compressed occupancy picture for monitoring.
"""
