"""The service runtime: the loop and its clocks, real-time set-up, supervisor, operator commands, telemetry,
systemd, flight recorder. The only room that imports ``drivers`` (CAN, Zenoh); may import every other controller room.
"""
