"""What keeps a person safe beyond the C-Force: stiffness policies (VST), plausibility checks (and the contact
and separation work as it comes). May import ``controller.control``, ``controller.perception``, ``controller.config``.
"""
