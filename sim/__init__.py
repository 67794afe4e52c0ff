"""Simulated SoftArm: plant, boards, scene and camera, lock-step runners, C-space simulator, experiments, demo, faults.
Imports ``controller`` and ``drivers``, never ``softarm`` (docs/architecture.md has the map).
"""
