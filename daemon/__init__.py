"""microrig's brain: geometry, control, vision, the 50 Hz loop, telemetry, recording, config, safety.

It talks to devices only through the interfaces in :mod:`drivers`.
"""
