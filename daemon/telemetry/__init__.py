"""zenoh telemetry and commands of the daemon.

Modules: :mod:`.keys` (the key expressions under ``microrig/<rig>/``), :mod:`.commands` (pure
parsing of command payloads and JSON replies), :mod:`.session` (zenoh configs: the daemon's
listening peer, the CLI's client, security files), :mod:`.server` (the daemon side: a sink
publishing state/events/images from its own thread, and the command queryables),
:mod:`.client` (the CLI side), :mod:`.images` (throttled, downsampled camera images).
"""
