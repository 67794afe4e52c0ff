"""Lock-step runners: plant, boards and service (and the camera with perception) in one process on simulated
time. May import every other sim room but ``sim.demo.lockstep`` and ``sim.experiments``.
"""
