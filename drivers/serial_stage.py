"""The base of stage controllers that talk over one :class:`~drivers.serial_link.SerialLink`.

The vendor driver builds ``self.link`` in its constructor; opening and closing the controller
is then opening and closing that link, the same for every serial vendor. Opening also sends a
bare line ending (``SerialLink.clear_partial_command``) before the driver identifies, so a
command a previous client left half-written cannot poison the first reply.

The serial vendors share one servo strategy (:mod:`drivers.servo`): the driver option
``servo`` picks small incremental moves or, where the controller can, jogs with speed
(:meth:`SerialStageController._set_servo_form`), and that form is the driver's ``_do_velocity``.
"""

from __future__ import annotations

from collections.abc import Mapping

from drivers.serial_link import SerialLink
from drivers.servo import FreeAxes, IncrementServo, JogServo, SendSteps, ServoForm, check_lead
from drivers.stage import StageController


class SerialStageController(StageController):
    """A :class:`StageController` that has a serial link (it is not one)."""

    link: SerialLink
    #: the servo form: ``"increment"`` (small relative moves) or ``"jog"`` (jog with speed).
    servo: str = "increment"
    _servo_form: ServoForm

    def _set_servo_form(
        self,
        servo: str,
        lead: float,
        *,
        free: FreeAxes,
        send: SendSteps,
        jog: JogServo | None = None,
        extra_lag: float = 0.0,
    ) -> None:
        """Validate the option ``servo`` and set up the form it names, with the driver's own
        commands: ``free`` and ``send`` for increments (:class:`~drivers.servo.IncrementServo`),
        ``jog`` for jogs (None: the controller has no jog form). ``lead``: the most travel (s
        of the commanded velocity) an increment may carry, checked whichever form is chosen;
        ``extra_lag`` (s): what else an increment waits for before the next (e.g. a
        controller's late busy bit)."""
        if servo not in ("jog", "increment"):
            raise ValueError(f"{self.device}: servo must be 'increment' or 'jog', got {servo!r}")
        form: ServoForm
        if servo == "increment":
            form = IncrementServo(self.axes, lead, free=free, send=send, extra_lag=extra_lag)
        elif jog is not None:
            check_lead(lead)  # one option for both forms: a bad lead is refused either way
            form = jog
        else:
            raise ValueError(f"{self.device}: this controller has no jog servo form")
        self._servo_form = form
        self.servo = form.name
        self.servo_increments = form.sends_increments
        if form.lag is not None:
            self.servo_lag = form.lag

    def _do_velocity(self, velocities: Mapping[str, float], changed: bool, elapsed: float) -> None:
        self._servo_form.step(velocities, changed, elapsed)

    def _do_open(self) -> None:
        self.link.open()
        self.link.clear_partial_command()

    def _do_close(self) -> None:
        self.link.close()
