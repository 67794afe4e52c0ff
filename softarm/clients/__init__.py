"""Client tools that talk to a running service over Zenoh (``softarm record``, its MCAP schemas), separate
processes, never the service's. May import ``drivers`` and ``controller`` (for payload schemas).
"""
