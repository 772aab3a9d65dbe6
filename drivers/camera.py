"""The camera interface every camera driver implements (Aravis, replay, simulated).

Lifecycle: the one of every device (:mod:`drivers.lifecycle`, the stage controllers' too)::

    configure()   open the device, identify it (refuse a wrong one), apply the settings
    activate()    start acquisition (the camera's own thread begins filling ``latest()``)
    deactivate()  stop acquisition; settings are kept
    close()       release the device (for good)

``with camera:`` configures, and closes on exit; acquisition starts with an explicit
``activate()``, as a stage's motion does. The device hooks ``_do_open``, ``_do_close``,
``_do_activate`` (start the stream) and ``_do_deactivate`` (stop it) have the stages' names.

Pixel conventions: a region of interest (:class:`Roi`) is always given in **full-sensor,
unbinned pixels** (x = column rightward, y = row downward, origin at the sensor's top-left).
With binning (h, v) the delivered image has ``height // v`` rows and ``width // h`` columns;
image pixel (r, c) covers sensor pixels ``x in [ox + c*h, ox + (c+1)*h)``,
``y in [oy + r*v, oy + (r+1)*v)``, where ``(ox, oy) = Frame.offset``. Drivers translate to
whatever unit the device uses (GenICam counts Width/OffsetX in binned pixels).

Times: exposure in seconds, frame rate in Hz, ``Frame.host_timestamp`` from
``time.monotonic()`` (s), ``Frame.device_timestamp_ns`` from the camera's own clock (ns).

Settings may be given before ``configure()``; they are stored and applied on configure
(and re-applied by a driver that reconnects). While acquiring, a setting that the device only
accepts when idle (ROI, binning) is applied by stopping and restarting acquisition.

Threading: the base class runs one acquisition thread per camera. It calls the driver's
:meth:`Camera._do_acquire`, keeps the newest frame for the non-blocking :meth:`latest`, wakes
:meth:`grab`, and counts dropped frames (gaps in ``frame_id`` plus losses the driver reports,
e.g. incomplete buffers or buffer underruns).

Recovery: an acquisition error does not end acquisition. The acquisition thread stops the
stream and closes the device (the driver's ``_do_deactivate``, ``_do_close``), then opens it again
(``_do_open``, every setting re-applied, ``_do_activate``): the first attempt after
``reopen_delay`` s, each failed one doubling the wait up to ``reopen_max_delay`` s. The reopened
device must be the same camera (vendor, model, serial, sensor size). Meanwhile :attr:`fault` is
an error of the acquisition error's type that says what the camera is doing, e.g. ``acquisition
error: control link lost; reopen failed: open: timeout; reopening in 0.4 s (attempt 3)``; it
clears with the first frame after a reopen. A driver whose errors a reopen cannot cure (a
recording's are in the file) says so in :meth:`Camera._recovers_from`: its fault stays until
acquisition is restarted (``deactivate()``, ``activate()``).
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from abc import abstractmethod
from dataclasses import dataclass, replace

import numpy as np

from drivers.errors import (
    DeviceError,
    DeviceTimeoutError,
    DisconnectedError,
    LimitError,
    NotConfiguredError,
    WrongDeviceError,
)
from drivers.lifecycle import Lifecycle, LifecycleDevice
from drivers.realtime import request_fifo

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Roi:
    """A region of interest in full-sensor, unbinned pixels (see module docstring)."""

    x: int
    y: int
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("x", "y", "width", "height"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
                raise TypeError(f"Roi.{name}: expected an integer pixel count, got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.x < 0 or self.y < 0:
            raise ValueError(f"Roi: offsets must be >= 0, got x={self.x}, y={self.y}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"Roi: size must be > 0, got {self.width}x{self.height}")

    def fits(self, sensor_width: int, sensor_height: int) -> bool:
        return self.x + self.width <= sensor_width and self.y + self.height <= sensor_height


class TriggerMode(enum.Enum):
    """How frames are started. ``FREE_RUN``: at the configured frame rate. ``SOFTWARE``: one
    frame per :meth:`Camera.trigger`. ``LINE0..LINE3``: on a rising edge of that input line."""

    FREE_RUN = "free-run"
    SOFTWARE = "software"
    LINE0 = "line0"
    LINE1 = "line1"
    LINE2 = "line2"
    LINE3 = "line3"

    @classmethod
    def parse(cls, value: TriggerMode | str) -> TriggerMode:
        if isinstance(value, TriggerMode):
            return value
        text = str(value).strip().lower()
        aliases = {"off": "free-run", "freerun": "free-run", "none": "free-run", "continuous": "free-run"}
        text = aliases.get(text, text)
        for mode in cls:
            if mode.value == text:
                return mode
        expected = ", ".join(m.value for m in cls)
        raise ValueError(f"trigger mode: expected one of {expected} (or 'off'), got {value!r}")


@dataclass(frozen=True)
class CameraSettings:
    """What a camera was asked for. ``roi=None``: the full sensor. ``exposure`` in s,
    ``gain`` in dB, ``frame_rate`` in Hz (free-run only)."""

    roi: Roi | None = None
    binning: tuple[int, int] = (1, 1)
    exposure: float = 5e-3
    gain: float = 0.0
    trigger: TriggerMode = TriggerMode.FREE_RUN
    frame_rate: float = 50.0


@dataclass(frozen=True)
class CameraInfo:
    """Identity of a camera: as found by discovery or read from the device on configure.
    ``protocol`` is e.g. ``"GigEVision"``, ``"USB3Vision"``, ``"replay"``, ``"sim"``;
    ``address`` how to reach it (IP address, USB id, file path); ``device_id`` the driver's
    own name for it (Aravis: ``"<vendor>-<serial>"``)."""

    vendor: str
    model: str
    serial: str
    protocol: str = ""
    address: str = ""
    device_id: str = ""


@dataclass(frozen=True, eq=False)
class Frame:
    """One image from a camera.

    Attributes:
        image: (H, W) uint8 or uint16, row 0 at the top.
        frame_id: the camera's frame counter (increasing; gaps are dropped frames).
        device_timestamp_ns: the camera's clock at exposure, ns (0 if the device has none).
        host_timestamp: ``time.monotonic()`` when the host received the frame, s.
        offset: (x, y) of the ROI on the full sensor, unbinned pixels.
        binning: (horizontal, vertical) binning factors.
    """

    image: np.ndarray
    frame_id: int
    device_timestamp_ns: int
    host_timestamp: float
    offset: tuple[int, int] = (0, 0)
    binning: tuple[int, int] = (1, 1)

    def __post_init__(self) -> None:
        if self.image.ndim != 2 or self.image.dtype not in (np.uint8, np.uint16):
            raise ValueError(
                f"Frame.image: expected a 2-D uint8 or uint16 array, got {self.image.dtype} "
                f"with shape {self.image.shape}"
            )

    @property
    def roi(self) -> Roi:
        """The sensor region this image covers, in full-sensor unbinned pixels."""
        h, w = self.image.shape
        return Roi(self.offset[0], self.offset[1], w * self.binning[0], h * self.binning[1])


@dataclass
class _Slot:
    """The newest frame and a counter of frames received, shared with the acquisition thread."""

    frame: Frame | None = None
    received: int = 0
    fault: DeviceError | None = None
    recovering: bool = False  # the fault is being recovered from (frames may come again)
    dropped: int = 0
    last_id: int | None = None


@dataclass
class _Recovery:
    """One episode of reopening after acquisition errors (the acquisition thread's own)."""

    error: DeviceError  #: the latest acquisition error
    attempts: int = 0  #: reopen attempts so far
    failure: DeviceError | None = None  #: why the last attempt failed (None: it succeeded)


_ALL_SETTINGS = frozenset(CameraSettings.__dataclass_fields__)


class Camera(LifecycleDevice):
    """Base of every camera (see module docstring). Subclasses implement the ``_do_`` hooks."""

    #: How long the acquisition thread blocks in one ``_do_acquire`` call (s); bounds stop latency.
    poll_interval: float = 0.05
    #: Wait before the first reopen after an acquisition error (s); doubled after each failed
    #: attempt, up to ``reopen_max_delay`` (s): a camera gone for long is retried every few
    #: seconds, neither hammered nor given up on.
    reopen_delay: float = 0.1
    reopen_max_delay: float = 5.0

    def __init__(self, name: str, settings: CameraSettings | None = None) -> None:
        super().__init__()
        self.name = name
        self._settings = settings or CameraSettings()
        self._acquiring = False
        self._lock = self._lifecycle_lock  # one lock for lifecycle, settings and reopening
        self._cond = threading.Condition()  # frames
        self._slot = _Slot()
        self._grabbed = 0  # value of ``_slot.received`` at the last grab()
        self._thread: threading.Thread | None = None
        self._run = threading.Event()
        self._halt = threading.Event()  # set when acquisition stops: ends a reopen's backoff wait at once
        self._opened = False  # the device is open (a recovery closes it between attempts)
        self._info: CameraInfo | None = None
        self._sensor: tuple[int, int] | None = None
        #: SCHED_FIFO priority asked for the acquisition thread when it starts (None: normal
        #: priority). A receive thread starved by other work on the host delivers frames late
        #: (or, on GigE, loses packets); set it below the control loop's priority.
        self.acquisition_priority: int | None = None
        #: What the acquisition thread got: "SCHED_FIFO <p>", or why it runs at normal priority.
        self.acquisition_scheduling = "not started"

    # ----------------------------------------------------------------- driver hooks
    @property
    def device_label(self) -> str:
        """How errors name this camera."""
        return f"camera {self.name}"

    @abstractmethod
    def _do_open(self) -> tuple[CameraInfo, tuple[int, int]]:
        """Open and identify the device (raise WrongDeviceError if it is not the configured
        one). Return its identity and full sensor size (width, height) in pixels. Called by
        ``configure()`` and by every reopen."""

    @abstractmethod
    def _do_close(self) -> None:
        """Release the device. Called with acquisition stopped."""

    @abstractmethod
    def _do_apply(self, settings: CameraSettings, changed: frozenset[str]) -> None:
        """Send the ``changed`` fields of ``settings`` to the device (acquisition stopped if
        ``roi`` or ``binning`` are among them). Validated by the base class already."""

    @abstractmethod
    def _do_activate(self) -> None:
        """Start acquisition on the device (``activate()``; again after a reopen or around a
        setting the device takes only when idle)."""

    @abstractmethod
    def _do_deactivate(self) -> None:
        """Stop acquisition on the device (``_do_acquire`` is no longer being called)."""

    @abstractmethod
    def _do_acquire(self, timeout: float) -> Frame | None:
        """Block up to ``timeout`` s for the next frame; None if none came. Runs in the
        acquisition thread only. Report lost frames with :meth:`_report_lost`."""

    def _do_trigger(self) -> None:
        """Fire one software trigger on the device."""
        raise NotImplementedError(f"{type(self).__name__} has no software trigger")

    def _recovers_from(self, error: DeviceError) -> bool:
        """Whether closing and reopening the device can cure this acquisition error (default:
        every one; a driver whose errors come back on every reopen says False)."""
        return True

    # ----------------------------------------------------------------- lifecycle
    @property
    def info(self) -> CameraInfo:
        if self._info is None:
            raise NotConfiguredError(self.device_label, "identity unknown before configure()")
        return self._info

    @property
    def sensor_size(self) -> tuple[int, int]:
        """Full sensor (width, height) in pixels; known after configure()."""
        if self._sensor is None:
            raise NotConfiguredError(self.device_label, "sensor size unknown before configure()")
        return self._sensor

    @property
    def settings(self) -> CameraSettings:
        return self._settings

    @property
    def acquiring(self) -> bool:
        return self._acquiring

    def _on_configure(self) -> None:
        self._bring_up(same_device=False)

    def _bring_up(self, same_device: bool) -> None:
        """Open the device and apply every setting (caller holds ``_lock``). ``same_device``:
        a reopen, which must find the camera it had (not one swapped in at its address)."""
        info, sensor = self._do_open()
        try:
            if same_device and self._info is not None:
                was = (self._info.vendor, self._info.model, self._info.serial, self._sensor)
                now = (info.vendor, info.model, info.serial, sensor)
                if now != was:
                    expected = _describe(self._info, self._sensor)
                    raise WrongDeviceError(
                        self.device_label, f"reopened {_describe(info, sensor)}, expected {expected}"
                    )
            self._info, self._sensor = info, sensor
            if self._settings.roi is not None:
                self._check_roi(self._settings.roi, self._settings.binning)
            self._do_apply(self._settings, _ALL_SETTINGS)
        except BaseException:
            self._do_close()
            raise
        self._opened = True

    def _on_activate(self) -> None:
        self._start_acquisition()

    def _on_deactivate(self) -> None:
        self._stop_acquisition()

    def _on_close(self) -> None:
        if self._opened:
            self._opened = False
            self._do_close()

    # ----------------------------------------------------------------- acquisition
    def _start_acquisition(self) -> None:
        """Start acquisition and the acquisition thread (idempotent): ``activate()``, and
        restarts while active."""
        with self._lock:
            if self._acquiring:
                return
            if not self._opened:  # stopped during a recovery, between close and reopen
                self._bring_up(same_device=True)
            with self._cond:
                self._slot.fault, self._slot.recovering = None, False
                self._slot.last_id = None
                self._grabbed = self._slot.received  # grab() returns frames of this run only
            self._do_activate()
            self._halt.clear()
            self._run.set()
            self._thread = threading.Thread(
                target=self._acquisition_loop, name=f"camera-{self.name}", daemon=True
            )
            self._acquiring = True
            self._thread.start()

    def _stop_acquisition(self) -> None:
        """Stop acquisition (idempotent): ``deactivate()``, and restarts while active.
        ``latest()`` keeps the last frame."""
        with self._lock:
            if not self._acquiring:
                return
            self._run.clear()
            self._halt.set()
            if self._thread is not None:
                self._thread.join()
                self._thread = None
            self._acquiring = False
            if self._opened:
                self._do_deactivate()

    def trigger(self) -> None:
        """Fire one software trigger (trigger mode must be ``software``). While the camera is
        being reopened this raises its :attr:`fault` at once: the caller (the loop) must not
        wait for a reopen."""
        if not self._lock.acquire(blocking=False):
            fault = self.fault
            if fault is not None:
                raise fault  # the acquisition thread holds the lock for a reopen
            self._lock.acquire()  # a settings change: brief
        try:
            self._require_state("trigger()", Lifecycle.INACTIVE, Lifecycle.ACTIVE)
            if self._settings.trigger is not TriggerMode.SOFTWARE:
                raise NotConfiguredError(
                    self.device_label,
                    f"software trigger needs trigger mode 'software', not {self._settings.trigger.value!r}",
                )
            if not self._opened:
                raise self.fault or DisconnectedError(self.device_label, "closed for a reopen")
            self._do_trigger()
        finally:
            self._lock.release()

    def latest(self) -> Frame | None:
        """The newest frame received, or None; never blocks on the device."""
        with self._cond:
            return self._slot.frame

    def grab(self, timeout: float = 1.0) -> Frame:
        """The next frame not yet returned by ``grab`` (the newest one if several arrived),
        received since acquisition last started, waiting up to ``timeout`` s. Raises
        DeviceTimeoutError, or the acquisition fault: at once if acquisition ended for good, at
        the timeout if the camera is being reopened (its frames may come within it)."""
        if not self._acquiring:
            raise NotConfiguredError(self.device_label, "grab() needs acquisition started")
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._slot.received == self._grabbed:
                fault = self._slot.fault
                if fault is not None and not self._slot.recovering:
                    raise fault
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    if fault is not None:
                        raise fault
                    raise DeviceTimeoutError(self.device_label, f"no frame within {timeout:g} s")
                self._cond.wait(remaining)
            self._grabbed = self._slot.received
            self._cond.notify_all()  # a lock-step source (replay) waits for its frame to be taken
            assert self._slot.frame is not None
            return self._slot.frame

    @property
    def dropped_frames(self) -> int:
        """Frames lost since configure: frame-id gaps plus losses the driver reported."""
        with self._cond:
            return self._slot.dropped

    @property
    def frames_received(self) -> int:
        with self._cond:
            return self._slot.received

    @property
    def fault(self) -> DeviceError | None:
        """Why no frames come now, or None: an acquisition error being recovered from (its
        message says what the camera is doing: see the module docstring), or one that stopped
        acquisition for good (:meth:`_recovers_from`)."""
        with self._cond:
            return self._slot.fault

    def _report_lost(self, count: int = 1, frame_id: int | None = None) -> None:
        """For drivers: ``count`` frames were lost (incomplete buffer, underrun). Pass the
        lost frame's id if known, so that it is counted once: not again as a gap after it, and
        not at all if a later frame already arrived (its gap counted it; an incomplete GigE
        frame is often given up only after newer frames completed)."""
        with self._cond:
            last = self._slot.last_id
            if frame_id is not None and last is not None and frame_id <= last:
                return
            if frame_id is not None and last is not None:
                # The ids between the last delivered frame and this lost one were lost too (an
                # underrun: no buffer to fill): the gap a delivered frame would have counted.
                count = max(count, frame_id - last)
            self._slot.dropped += count
            if frame_id is not None:
                self._slot.last_id = frame_id

    def _set_thread_priority(self) -> None:
        self.acquisition_scheduling = request_fifo(self.acquisition_priority)

    def _acquisition_loop(self) -> None:
        self._set_thread_priority()
        recovery: _Recovery | None = None
        while self._run.is_set():
            try:
                frame = self._do_acquire(self.poll_interval)
            except Exception as exc:  # noqa: BLE001 - any failure is a camera fault, not the thread's end
                error = self._device_error(exc, "acquisition failed")
                if not self._recovers_from(error):
                    self._set_fault(error, recovering=False)
                    return
                recovery = self._recover(error, recovery)
                if recovery is None:
                    return  # stopped while recovering
                continue
            if frame is None:
                continue
            if self._deliver(frame, recovered=recovery is not None) and recovery is not None:
                log.warning(
                    "%s: recovered: frames again after %d reopen attempt(s)",
                    self.device_label,
                    recovery.attempts,
                )
                recovery = None

    def _recover(self, error: DeviceError, recovery: _Recovery | None) -> _Recovery | None:
        """Close the device and reopen it with backoff until a reopen succeeds (the episode,
        kept until the first frame: a reopen that fails again at once backs off further) or
        acquisition is stopped (None). :attr:`fault` says what is being done."""
        if recovery is None:
            recovery = _Recovery(error)
            log.warning("%s: acquisition error: %s; reopening the camera", self.device_label, error)
        else:
            recovery.error, recovery.failure = error, None
        # Published before the lock is taken: trigger() relies on it (see there).
        self._set_fault(self._recovery_fault(recovery, "closing the camera to reopen it"))
        if not self._holding_lock():
            return None
        try:
            for hook in (self._do_deactivate, self._do_close):
                try:
                    hook()
                except Exception as exc:  # noqa: BLE001 - the device is being given up anyway
                    log.debug("%s: %s while recovering: %r", self.device_label, hook.__name__, exc)
            self._opened = False
        finally:
            self._lock.release()
        while True:
            attempt = recovery.attempts + 1
            delay = min(self.reopen_delay * 2.0 ** (attempt - 1), self.reopen_max_delay)
            self._set_fault(self._recovery_fault(recovery, f"reopening in {delay:.2g} s (attempt {attempt})"))
            if self._halt.wait(delay) or not self._holding_lock():
                return None
            recovery.attempts = attempt
            try:
                self._bring_up(same_device=True)
                try:
                    self._do_activate()
                except BaseException:
                    self._opened = False
                    self._do_close()
                    raise
            except Exception as exc:  # noqa: BLE001 - reported in the fault, tried again
                recovery.failure = self._device_error(exc, "reopen failed")
                log.info("%s: reopen attempt %d failed: %s", self.device_label, attempt, recovery.failure)
                continue
            finally:
                self._lock.release()
            recovery.failure = None
            with self._cond:
                self._slot.last_id = None  # a reopened device may count its frames from 1 again
            waiting = f"reopened (attempt {attempt}), waiting for a frame"
            self._set_fault(self._recovery_fault(recovery, waiting))
            log.info("%s: reopened (attempt %d)", self.device_label, attempt)
            return recovery

    def _holding_lock(self) -> bool:
        """Take ``_lock`` for the acquisition thread, unless acquisition is being stopped:
        ``_stop_acquisition()`` holds the lock while it joins this thread, so waiting for it
        would deadlock."""
        while self._run.is_set():
            if self._lock.acquire(timeout=self.poll_interval):
                if self._run.is_set():
                    return True
                self._lock.release()
        return False

    def _recovery_fault(self, recovery: _Recovery, doing: str) -> DeviceError:
        text = f"acquisition error: {self._cause(recovery.error)}"
        if recovery.failure is not None:
            text += f"; reopen failed: {self._cause(recovery.failure)}"
        fault = _like(recovery.error, self.device_label, f"{text}; {doing}")
        fault.__cause__ = recovery.failure or recovery.error
        return fault

    def _cause(self, error: DeviceError) -> str:
        return error.cause if error.device == self.device_label else str(error)

    def _device_error(self, exc: Exception, doing: str) -> DeviceError:
        if isinstance(exc, DeviceError):
            return exc
        # Not a driver's typed error: a bug in a hook. Kept with its traceback in the log.
        log.error("%s: %s", self.device_label, doing, exc_info=exc)
        error = DeviceError(self.device_label, f"{doing}: {type(exc).__name__}: {exc}")
        error.__cause__ = exc
        return error

    def _set_fault(self, fault: DeviceError | None, recovering: bool = True) -> None:
        with self._cond:
            self._slot.fault, self._slot.recovering = fault, recovering and fault is not None
            self._cond.notify_all()

    def _deliver(self, frame: Frame, recovered: bool = False) -> bool:
        """Keep ``frame`` as the newest (True), unless it is not newer than the last one.
        ``recovered``: the first frame after a reopen, which clears the fault with it."""
        with self._cond:
            slot = self._slot
            if slot.last_id is not None:
                if frame.frame_id <= slot.last_id:
                    return False  # a repeated or stale buffer is not a new frame
                slot.dropped += frame.frame_id - slot.last_id - 1
            slot.last_id = frame.frame_id
            slot.frame = frame
            slot.received += 1
            if recovered:
                slot.fault, slot.recovering = None, False
            self._cond.notify_all()
            return True

    # ----------------------------------------------------------------- settings
    def set_roi(self, x: int, y: int, width: int, height: int) -> None:
        """Region of interest in full-sensor unbinned pixels."""
        self._change(roi=Roi(x, y, width, height))

    def clear_roi(self) -> None:
        """Use the full sensor."""
        self._change(roi=None)

    def set_binning(self, h: int, v: int) -> None:
        for name, value in (("horizontal", h), ("vertical", v)):
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
                raise ValueError(f"binning {name}: expected an integer >= 1, got {value!r}")
        self._change(binning=(int(h), int(v)))

    def set_exposure(self, seconds: float) -> None:
        seconds = float(seconds)
        if not (seconds > 0.0) or seconds == float("inf"):
            raise ValueError(f"exposure: expected a finite time > 0 s, got {seconds!r}")
        self._change(exposure=seconds)

    def set_gain(self, db: float) -> None:
        db = float(db)
        if db != db or abs(db) == float("inf"):
            raise ValueError(f"gain: expected a finite value in dB, got {db!r}")
        self._change(gain=db)

    def set_trigger(self, mode: TriggerMode | str) -> None:
        self._change(trigger=TriggerMode.parse(mode))

    def set_frame_rate(self, hz: float) -> None:
        hz = float(hz)
        if not (hz > 0.0) or hz == float("inf"):
            raise ValueError(f"frame rate: expected a finite rate > 0 Hz, got {hz!r}")
        self._change(frame_rate=hz)

    def _change(self, **fields: object) -> None:
        with self._lock:
            new = replace(self._settings, **fields)  # type: ignore[arg-type]
            changed = frozenset(k for k in fields if getattr(new, k) != getattr(self._settings, k))
            if not changed:
                return
            if self._lifecycle not in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):  # no device open
                self._settings = new
                return
            if new.roi is not None and changed & {"roi", "binning"}:
                self._check_roi(new.roi, new.binning)
            if not self._opened:  # closed by a recovery: its reopen applies every setting
                self._settings = new
                return
            restart = self._acquiring and bool(changed & {"roi", "binning"})
            if restart:
                self._stop_acquisition()
            try:
                try:
                    self._do_apply(new, changed)
                except DeviceError:
                    # Part of the change may have reached the device: put the old values back
                    # (best effort) so that device and ``settings`` agree.
                    try:
                        self._do_apply(self._settings, changed)
                    except DeviceError:
                        pass
                    raise
                self._settings = new
            finally:
                if restart:
                    self._start_acquisition()

    def _check_roi(self, roi: Roi, binning: tuple[int, int]) -> None:
        width, height = self.sensor_size
        if not roi.fits(width, height):
            raise LimitError(
                self.device_label,
                f"ROI {roi.width}x{roi.height}+{roi.x}+{roi.y} leaves the {width}x{height} sensor",
            )
        if roi.width % binning[0] or roi.height % binning[1]:
            raise LimitError(
                self.device_label,
                f"ROI {roi.width}x{roi.height} is not a multiple of binning {binning[0]}x{binning[1]}",
            )

    def effective_roi(self) -> Roi:
        """The requested ROI, or the full sensor."""
        if self._settings.roi is not None:
            return self._settings.roi
        width, height = self.sensor_size
        return Roi(0, 0, width, height)


#: Camera drivers by configuration name (``"sim"`` lives in sim_backends: the composition root
#: builds it). Imported lazily, so a missing Aravis only affects ``"aravis"``.
CAMERA_DRIVERS: dict[str, str] = {
    "aravis": "drivers.aravis_camera:AravisCamera",
    "replay": "drivers.replay_camera:ReplayCamera",
}


def _describe(info: CameraInfo, sensor: tuple[int, int] | None) -> str:
    size = f" ({sensor[0]}x{sensor[1]})" if sensor else ""
    return f"{info.vendor} {info.model} serial {info.serial}{size}"


def _like(error: DeviceError, device: str, message: str) -> DeviceError:
    """A new error of ``error``'s type (a DisconnectedError stays one) with this message."""
    try:
        return type(error)(device, message)
    except TypeError:  # a driver's subclass with another signature
        return DeviceError(device, message)


def create_camera(
    driver: str, name: str, device: str, settings: CameraSettings | None = None, **options: object
) -> Camera:
    """Build (not configure) a camera from configuration: ``aravis`` opens the camera whose
    serial number is ``device`` (found by discovery, or at ``options["address"]``); ``replay``
    serves the recording at path ``device`` (options ``speed``, ``loop``)."""
    import importlib

    try:
        target = CAMERA_DRIVERS[driver]
    except KeyError:
        known = ", ".join(sorted(CAMERA_DRIVERS))
        raise KeyError(f"camera {name}: unknown camera driver {driver!r}; known: {known}") from None
    module_name, _, class_name = target.partition(":")
    cls = getattr(importlib.import_module(module_name), class_name)
    if driver == "aravis":
        return cls(name, serial=device, settings=settings, **options)
    return cls(device, name, settings=settings, **options)
