"""Key expressions of one rig on zenoh (all under ``microrig/<rig>/``).

``state``: one JSON ``CycleSnapshot`` per cycle; ``event``: one JSON ``ModeEvent`` per mode
change or fault; ``image/<camera>``: throttled downsampled frames (the JSON format of
:mod:`drivers.image_channel`); ``cmd/<name>``: the command queryables.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

#: Command names, i.e. the queryables ``microrig/<rig>/cmd/<name>``.
COMMAND_NAMES: tuple[str, ...] = ("goal", "stop", "estop", "resume", "status")

_NAME = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def check_name(value: str, what: str) -> str:
    """A rig or camera name: 1-64 of ``A-Z a-z 0-9 _ -`` (no zenoh wildcards or separators)."""
    if not isinstance(value, str) or not _NAME.match(value):
        raise ValueError(f"{what}: expected 1-64 characters of A-Z, a-z, 0-9, '_', '-', got {value!r}")
    return value


@dataclass(frozen=True)
class RigKeys:
    rig: str

    def __post_init__(self) -> None:
        check_name(self.rig, "rig name")

    @property
    def prefix(self) -> str:
        return f"microrig/{self.rig}"

    @property
    def state(self) -> str:
        return f"{self.prefix}/state"

    @property
    def event(self) -> str:
        return f"{self.prefix}/event"

    def image(self, camera: str) -> str:
        return f"{self.prefix}/image/{check_name(camera, 'camera name')}"

    def command(self, name: str) -> str:
        if name not in COMMAND_NAMES:
            raise ValueError(f"command: expected one of {', '.join(COMMAND_NAMES)}, got {name!r}")
        return f"{self.prefix}/cmd/{name}"
