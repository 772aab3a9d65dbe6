"""The drivers' one exception hierarchy. Every message names the device and the cause.

``DeviceError`` is the base; the daemon maps any of them to a safe hold.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from drivers.lifecycle import Lifecycle


class DeviceError(Exception):
    """Base of every driver error. ``device`` names the device (e.g. ``"suruga-ds102 /dev/ttyUSB0"``)."""

    def __init__(self, device: str, message: str) -> None:
        super().__init__(f"{device}: {message}")
        self.device = device
        self.cause = message


class DeviceTimeoutError(DeviceError):
    """The device did not answer (or did not finish) within the allowed time."""


class ProtocolError(DeviceError):
    """A reply that does not parse: garbled, truncated, unexpected, or an ``NG``/error code."""


class GarbledReplyError(ProtocolError):
    """A reply with bytes no ASCII controller sends (noise): what a wrong baud rate or a bad
    cable gives, not another device."""


class LimitError(DeviceError):
    """A move would leave the soft limits, or a hardware limit switch was hit."""


class NotConfiguredError(DeviceError):
    """An operation needs a lifecycle state (configured / active) the device is not in."""


class LifecycleError(NotConfiguredError):
    """A lifecycle transition (``configure``, ``activate``, ``deactivate``) asked for in a state
    that does not have it (:mod:`drivers.lifecycle`); nothing was done. ``state`` is the
    device's state, ``transition`` the one asked for, ``needed`` the state it starts from."""

    def __init__(self, device: str, state: Lifecycle, transition: str, needed: Lifecycle) -> None:
        super().__init__(device, f"{transition}() needs state {needed.value}, not {state.value}")
        self.state = state
        self.transition = transition
        self.needed = needed


class WrongDeviceError(DeviceError):
    """The device on the port (or bus, or network) is not the one configured."""


class DisconnectedError(DeviceError):
    """The port, bus or camera went away (unplugged, closed, link down)."""


class StuckAxisError(DeviceError):
    """An axis stopped short of where it was commanded (stalled, jammed, slipping motor).
    ``axis`` is the controller's axis name. Readings at rest cannot show it freed again."""

    def __init__(self, device: str, axis: str, message: str) -> None:
        super().__init__(device, message)
        self.axis = axis
