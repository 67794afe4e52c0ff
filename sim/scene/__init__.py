"""The simulated world the camera sees: shapes and rooms, and the simulated depth camera.
May import ``controller`` and ``drivers``, and ``sim.plant``.
"""
