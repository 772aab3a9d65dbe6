"""The daemon's runtime: the 50 Hz loop, its safety modes, the per-cycle snapshot and the
commands going into the loop.

Modules: :mod:`.snapshot` (values crossing the loop boundary: ``CycleSnapshot``,
``ModeEvent``, ``Command`` and the thread-safe ``CommandInbox``), :mod:`.sinks` (the off-loop
sink thread), :mod:`.modes` (the state machine), :mod:`.ports` (the small interfaces the loop
is written against), :mod:`.actuation` (the rig axes: state, hazards, limits),
:mod:`.control_adapter` (the paper's controller and the kinematics as the loop's control law),
:mod:`.loop` (the loop itself), :mod:`.assemble` (config -> stages, axes, loop),
:mod:`.sdnotify` (systemd notifications).
"""
