"""Simulated SoftArm plant: pymunk arm, McKibben muscles, valves, sensors, force plate."""
