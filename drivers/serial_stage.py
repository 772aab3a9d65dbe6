"""The base of stage controllers that talk over one :class:`~drivers.serial_link.SerialLink`.

The vendor driver builds ``self.link`` in its constructor; opening and closing the controller
is then opening and closing that link, the same for every serial vendor. Opening also sends a
bare line ending (``SerialLink.clear_partial_command``) before the driver identifies, so a
command a previous client left half-written cannot poison the first reply.
"""

from __future__ import annotations

from drivers.serial_link import SerialLink
from drivers.stage import StageController


class SerialStageController(StageController):
    """A :class:`StageController` that has a serial link (it is not one)."""

    link: SerialLink

    def _do_open(self) -> None:
        self.link.open()
        self.link.clear_partial_command()

    def _do_close(self) -> None:
        self.link.close()
