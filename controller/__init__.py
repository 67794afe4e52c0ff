"""softarm controller service: loop, models, C-obstacle, C-Force, VST, supervisor, telemetry."""
