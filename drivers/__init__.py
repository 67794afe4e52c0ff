"""Hardware abstraction: CAN board protocol and proxies, camera driver, Zenoh wire formats."""
