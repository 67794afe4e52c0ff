"""Depth perception: arm depth maps, C-obstacle update from depth frames (paper §II)."""
