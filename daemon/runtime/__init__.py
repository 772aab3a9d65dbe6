"""The daemon's runtime: the 50 Hz loop, its safety modes, the per-cycle snapshot and the
commands going into the loop.

Modules: :mod:`.snapshot` (values crossing the loop boundary: ``CycleSnapshot``,
``ModeEvent``, ``Command`` and the thread-safe ``CommandInbox``), :mod:`.sinks` (the
off-loop sink thread), :mod:`.modes` (the state machine), :mod:`.loop` (the loop itself).
"""
