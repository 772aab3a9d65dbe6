"""Device drivers: stage controllers and cameras. Knows devices, never the rig's logic.

This package imports nothing else of microrig's.
"""
