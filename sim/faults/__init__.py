"""Fault injection into a running plant over Zenoh, and bounded seeded fuzzing of the controller's inputs.
May import ``sim.plant``, ``sim.boards``, ``controller`` and ``drivers``.
"""
