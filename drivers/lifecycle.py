"""One lifecycle for every device, stages and cameras alike (after ros2_control's hardware
component lifecycle): one state enum, one set of transitions, one error for a wrong one, one
set of hook names, one meaning of ``with device:``.

States and transitions::

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE
                                  INACTIVE <--deactivate()-- ACTIVE
    any state --close()--> FINALIZED (for good)

* ``configure()``, from UNCONFIGURED only: open the link, identify the device (refusing a wrong
  one), read it. INACTIVE: readable, commanding nothing (a stage does not move, a camera does
  not acquire). If it fails the device stays UNCONFIGURED (the hook released what it opened)
  and it may be tried again.
* ``activate()``, from INACTIVE only: the device may act (a stage's motors are energised and
  it takes motion commands; a camera acquires). If it fails the device stays INACTIVE.
* ``deactivate()``, from ACTIVE only: the device is INACTIVE at once (commands are refused from
  that instant), then it is stopped; an error of the stopping is raised afterwards.
* ``close()``, from any state, idempotent: an ACTIVE device is deactivated first (an error of
  that is logged and closing goes on), then the link is released. FINALIZED is final: a
  device object is not reused, a new one is built.

A transition asked for in a state that does not have it raises :class:`drivers.errors.
LifecycleError` (naming the device, its state and the transition) and changes nothing.
Re-configuring a configured device is one of those: a silent no-op would let a caller believe
the device was opened and identified again, and reopening it under a running I/O worker or
acquisition would disturb a device in use. To start afresh: ``close()`` and build a new one.

``with device:`` means ``configure()`` on entry and ``close()`` on exit, from whatever state the
block left it in. It does not activate: activating a stage may move it (motors energised,
brakes released), so activation is an explicit call for every kind of device, and leaving the
block always releases the device.

Hooks: :class:`LifecycleDevice` holds the state and runs the transitions (the template
methods); each device ABC (:class:`drivers.stage.StageController`,
:class:`drivers.camera.Camera`) implements ``_on_configure``, ``_on_activate``,
``_on_deactivate`` and ``_on_close`` with its own bookkeeping (I/O worker, acquisition thread)
and calls the drivers' device hooks, which have the same names in both: ``_do_open``,
``_do_close``, ``_do_activate``, ``_do_deactivate``.
"""

from __future__ import annotations

import abc
import enum
import logging
import threading
from typing import Literal, Self

from drivers.errors import LifecycleError, NotConfiguredError

_logger = logging.getLogger(__name__)


class Lifecycle(enum.Enum):
    """The state of a device (see the module docstring)."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"


Transition = Literal["configure", "activate", "deactivate", "close"]

#: The state each transition but ``close`` starts from (``close`` starts from any).
_FROM: dict[Transition, Lifecycle] = {
    "configure": Lifecycle.UNCONFIGURED,
    "activate": Lifecycle.INACTIVE,
    "deactivate": Lifecycle.ACTIVE,
}


class LifecycleDevice(abc.ABC):
    """Base of every device ABC: the lifecycle state machine (see the module docstring).

    Transitions are serialised by ``_lifecycle_lock`` (re-entrant; a device ABC may use it for
    its own state too). The ``_on_*`` hooks run with it held.
    """

    def __init__(self) -> None:
        self._lifecycle = Lifecycle.UNCONFIGURED
        self._lifecycle_lock = threading.RLock()

    @property
    @abc.abstractmethod
    def device_label(self) -> str:
        """How errors name this device (e.g. ``"suruga-ds102 /dev/ttyUSB0"``, ``"camera cam0"``)."""

    @property
    def lifecycle(self) -> Lifecycle:
        return self._lifecycle

    # ----------------------------------------------------------------- transitions

    def configure(self) -> None:
        """UNCONFIGURED -> INACTIVE: open, identify and read the device. Blocking; raises the
        ``DeviceError`` that stopped it (the device then stays UNCONFIGURED)."""
        with self._lifecycle_lock:
            self._begin("configure")
            self._on_configure()
            self._lifecycle = Lifecycle.INACTIVE

    def activate(self) -> None:
        """INACTIVE -> ACTIVE: the device may act (a stage may move). On an error it stays
        INACTIVE."""
        with self._lifecycle_lock:
            self._begin("activate")
            self._on_activate()
            self._lifecycle = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        """ACTIVE -> INACTIVE: commands are refused at once, then the device is stopped."""
        with self._lifecycle_lock:
            self._begin("deactivate")
            self._lifecycle = Lifecycle.INACTIVE
            self._on_deactivate()

    def close(self) -> None:
        """Any state -> FINALIZED: deactivate if active, release the device. Idempotent."""
        with self._lifecycle_lock:
            was = self._lifecycle
            if was is Lifecycle.FINALIZED:
                return
            if was is Lifecycle.ACTIVE:
                self._lifecycle = Lifecycle.INACTIVE
                try:
                    self._on_deactivate()
                except Exception as err:  # noqa: BLE001 - closing must still release the device
                    _logger.warning("%s: deactivate on close failed: %s", self.device_label, err)
            self._lifecycle = Lifecycle.FINALIZED
            if was is not Lifecycle.UNCONFIGURED:  # nothing is open before a configure
                self._on_close()

    def __enter__(self) -> Self:
        """``configure()`` (not ``activate()``: see the module docstring)."""
        self.configure()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- for the device ABCs

    def _begin(self, transition: Transition) -> None:
        if self._lifecycle is not _FROM[transition]:
            raise LifecycleError(self.device_label, self._lifecycle, transition, _FROM[transition])

    def _require_state(self, what: str, *states: Lifecycle) -> None:
        """Refuse an operation (not a transition: ``move_to()``, ``trigger()``) outside
        ``states`` with a ``NotConfiguredError``."""
        if self._lifecycle not in states:
            wanted = " or ".join(s.value for s in states)
            raise NotConfiguredError(
                self.device_label, f"{what} needs state {wanted}, not {self._lifecycle.value}"
            )

    @abc.abstractmethod
    def _on_configure(self) -> None:
        """Open, identify and read the device; on an error release what was opened, then raise."""

    @abc.abstractmethod
    def _on_activate(self) -> None:
        """Let the device act; on an error leave it as inactive as it was, then raise."""

    @abc.abstractmethod
    def _on_deactivate(self) -> None:
        """Stop the device acting (the state is INACTIVE already)."""

    @abc.abstractmethod
    def _on_close(self) -> None:
        """Release the device (configured before; never active here)."""


__all__ = ["Lifecycle", "LifecycleDevice", "Transition"]
