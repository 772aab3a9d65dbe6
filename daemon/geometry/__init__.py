"""Certified distance between solid cylinders: the projection method of the reference paper,
extended to finite cylinders, overlap depth and every degenerate pose."""

from daemon.geometry.types import Body, Cylinder, Separation

__all__ = ["Body", "Cylinder", "Separation"]
