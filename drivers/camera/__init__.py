"""Depth camera side of the system: the wire format, frame sources (file, OpenCV device) and the publisher."""
