"""Models and control laws: arm kinematics and gravity, muscles and their inverse, the Arimoto controller,
the reference trajectory, the joint estimator. Imports numpy and ``controller.config`` only.
"""
