"""Simulated SoftArm: pymunk plant, CAN boards, scene and depth camera, C-space simulator, experiments."""
