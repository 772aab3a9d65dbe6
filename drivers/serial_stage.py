"""The base of stage controllers that talk over one :class:`~drivers.serial_link.SerialLink`.

The vendor driver builds ``self.link`` in its constructor; opening and closing the controller
is then opening and closing that link, the same for every serial vendor. Opening also sends a
bare line ending (``SerialLink.clear_partial_command``) before the driver identifies, so a
command a previous client left half-written cannot poison the first reply.

The serial vendors share one servo form set-up (:meth:`SerialStageController._set_servo_form`):
small incremental moves (``ServoIncrements``) or, where the controller can, jogs with speed.
"""

from __future__ import annotations

from drivers.serial_link import SerialLink
from drivers.stage import ServoIncrements, StageController


class SerialStageController(StageController):
    """A :class:`StageController` that has a serial link (it is not one)."""

    link: SerialLink
    #: the servo form: ``"increment"`` (small relative moves) or ``"jog"`` (jog with speed).
    servo: str = "increment"
    _increments: ServoIncrements

    def _set_servo_form(self, servo: str, lead: float, *, extra_lag: float = 0.0) -> None:
        """Validate and set the servo form. ``lead``: the most travel (s of the commanded
        velocity) an increment may carry; ``extra_lag`` (s): what else an increment waits for
        before the next (e.g. a controller's late busy bit)."""
        if servo not in ("jog", "increment"):
            raise ValueError(f"{self.device}: servo must be 'increment' or 'jog', got {servo!r}")
        self.servo = servo
        self._increments = ServoIncrements(self.axes, lead)
        self.servo_increments = servo == "increment"
        if self.servo_increments:
            # The next increment waits for this one to end (and for extra_lag).
            self.servo_lag = lead + extra_lag + 0.05

    def _do_open(self) -> None:
        self.link.open()
        self.link.clear_partial_command()

    def _do_close(self) -> None:
        self.link.close()
