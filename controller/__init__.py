"""softarm controller service, in rooms: control (models, laws), perception, cforce, safety, service (runtime), config.
Imports ``drivers``, never ``sim`` or ``softarm`` (docs/architecture.md has the map).
"""
