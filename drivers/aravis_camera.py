"""GigE Vision and USB3 Vision cameras through Aravis 0.8 (GObject introspection).

Targets the rig's Allied Vision Prosilica GC2450 (GigE Vision) and Point Grey / FLIR
GS3-U3-50S5M-C (USB3 Vision); any GenICam camera Aravis opens works the same way. Aravis comes
from Debian (``gir1.2-aravis-0.8``, installed by ``deploy/install-system-deps.sh``); the venv
must be made from Debian's Python with ``--system-site-packages`` so that ``gi`` imports.

Opening: by ``address`` (IP address; needed on networks where discovery does not reach, e.g.
loopback tests), by Aravis ``device_id`` (``"<vendor>-<serial>"`` as listed by
:func:`list_cameras`), or by ``serial`` (found through discovery). Whatever the route, the
device's vendor / model / serial are read and compared with the expected ones: a mismatch
raises :class:`WrongDeviceError` before anything is written to the camera.

GenICam features used (SFNC names, with the older names the GC2450 uses):

* ROI: ``BinningHorizontal``/``BinningVertical`` first (they change the Width bounds), then
  ``OffsetX/Y = 0``, ``Width``, ``Height``, then ``OffsetX``, ``OffsetY``; all in binned pixels
  (our :class:`~drivers.camera.Roi` is unbinned: divided here). Bounds and increments are read
  from the camera and checked here, since Aravis writes out-of-range values without complaint.
* Exposure: ``ExposureTime`` if it is a float feature (SFNC, FLIR), else ``ExposureTimeAbs``
  (Prosilica GC, Aravis fake); both in µs.
* Gain: ``Gain`` (float, dB) if present, else ``GainRaw`` (integer; dB on Prosilica GC,
  device units elsewhere). ``ExposureAuto`` / ``GainAuto`` are switched ``Off`` first.
* Trigger: ``TriggerSelector = FrameStart``, ``TriggerMode = On``, ``TriggerSource = Software |
  LineN``, ``TriggerActivation = RisingEdge`` (``arv_camera_set_trigger``); free-run clears
  every trigger; software trigger executes ``TriggerSoftware``.
* Frame rate (free-run): Prosilica → ``AcquisitionFrameRateAbs``; Point Grey / FLIR →
  ``AcquisitionFrameRateEnable`` (or ``…Enabled``) = true, ``AcquisitionFrameRateAuto = Off``,
  ``AcquisitionFrameRate``; others → the enable flag if present, then ``AcquisitionFrameRate``
  or ``AcquisitionFrameRateAbs``. See :func:`frame_rate_plan`. The CCDs of both rig cameras
  give ~15 fps at full frame: 50 Hz needs an ROI (fewer rows).

Streaming: a pool of ``n_buffers`` buffers sized to the payload, re-made on each start; a buffer
whose status is not SUCCESS (missing packets, size mismatch, timeout) counts as one dropped frame
under its own id; GigE Vision 1.x 16-bit block ids (1..65535, 0 never used) are unwrapped into an
increasing counter, so gaps between received ids are dropped frames too (buffer underruns show up
as such gaps). Device timestamps are Aravis's ns values. A lost control link ("control-lost"
signal, heartbeat failure) becomes a :class:`DisconnectedError` fault.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.camera import Camera, CameraInfo, CameraSettings, Frame, Roi, TriggerMode
from drivers.errors import (
    DeviceError,
    DeviceTimeoutError,
    DisconnectedError,
    LimitError,
    ProtocolError,
    WrongDeviceError,
)
from drivers.frame_pool import FramePool

log = logging.getLogger(__name__)

INSTALL_HINT = (
    "Aravis 0.8 is not importable: install the Debian packages with `deploy/install-system-deps.sh` "
    "(gir1.2-aravis-0.8, python3-gi) and run from a venv created by Debian's /usr/bin/python3 "
    "with --system-site-packages (`make test` builds one)"
)

_aravis_module: Any = None


def aravis() -> Any:
    """The ``gi.repository.Aravis`` module, or a DeviceError that says how to install it."""
    global _aravis_module
    if _aravis_module is None:
        try:
            import gi

            gi.require_version("Aravis", "0.8")
            from gi.repository import Aravis
        except (ImportError, ValueError) as err:
            raise DeviceError("aravis", f"{INSTALL_HINT} ({err})") from err
        _aravis_module = Aravis
    return _aravis_module


def list_cameras() -> list[CameraInfo]:
    """Every camera Aravis discovers (GigE Vision broadcast on all interfaces, USB3 Vision)."""
    arv = aravis()
    arv.update_device_list()
    return [
        CameraInfo(
            vendor=arv.get_device_vendor(i) or "",
            model=arv.get_device_model(i) or "",
            serial=arv.get_device_serial_nbr(i) or "",
            protocol=arv.get_device_protocol(i) or "",
            address=arv.get_device_address(i) or "",
            device_id=arv.get_device_id(i) or "",
        )
        for i in range(arv.get_n_devices())
    ]


# ---------------------------------------------------------------------- feature plans (pure)
PROSILICA_VENDORS = ("prosilica", "allied vision")
POINT_GREY_VENDORS = ("point grey", "flir")


def frame_rate_plan(vendor: str, hz: float, has: Callable[[str], bool]) -> list[tuple[str, object]]:
    """The feature writes that set a free-run frame rate of ``hz`` on a camera whose
    ``DeviceVendorName`` is ``vendor``; ``has(name)`` tells whether the camera has a feature."""
    lowered = vendor.lower()
    plan: list[tuple[str, object]] = []
    enable = next((f for f in ("AcquisitionFrameRateEnable", "AcquisitionFrameRateEnabled") if has(f)), None)
    if any(lowered.startswith(v) for v in PROSILICA_VENDORS) and has("AcquisitionFrameRateAbs"):
        return [("AcquisitionFrameRateAbs", hz)]
    if any(lowered.startswith(v) for v in POINT_GREY_VENDORS):
        # Older Point Grey firmware spells it "...Enabled" (Aravis prefers that one too).
        pg_enable = "AcquisitionFrameRateEnabled" if has("AcquisitionFrameRateEnabled") else enable
        if pg_enable:
            plan.append((pg_enable, True))
        if has("AcquisitionFrameRateAuto"):
            plan.append(("AcquisitionFrameRateAuto", "Off"))
        plan.append(("AcquisitionFrameRate", hz))
        return plan
    if enable:
        plan.append((enable, True))
    if has("AcquisitionFrameRate"):
        plan.append(("AcquisitionFrameRate", hz))
    elif has("AcquisitionFrameRateAbs"):
        plan.append(("AcquisitionFrameRateAbs", hz))
    else:
        raise LimitError(vendor or "camera", "no AcquisitionFrameRate feature: frame rate is not settable")
    return plan


def exposure_feature(is_float: Callable[[str], bool]) -> str:
    """``ExposureTime`` when it is a float feature (SFNC), else the older ``ExposureTimeAbs``."""
    return "ExposureTime" if is_float("ExposureTime") else "ExposureTimeAbs"


class FrameIdUnwrapper:
    """Turns GigE Vision 1.x block ids (16 bit, 1..65535, 0 reserved, wrapping 65535 → 1) into
    an increasing counter. Ids above 65535 (64-bit extended ids, USB3 Vision) pass through."""

    MODULUS = 65535

    def __init__(self) -> None:
        self._last_raw: int | None = None
        self._value = 0

    def reset(self) -> None:
        self._last_raw = None

    def __call__(self, raw: int) -> int:
        if self._last_raw is None or raw > self.MODULUS or self._last_raw > self.MODULUS:
            self._value = raw if self._last_raw is None or raw > self.MODULUS else self._value
            self._last_raw = raw
            return self._value
        delta = (raw - self._last_raw) % self.MODULUS
        if delta > self.MODULUS // 2:
            return self._value - (self.MODULUS - delta)  # an older (late) buffer
        self._value += delta
        self._last_raw = raw
        return self._value


@dataclass(frozen=True)
class _Layout:
    width: int  # binned pixels
    height: int
    dtype: np.dtype
    binning: tuple[int, int]


_PIXEL_FORMATS = {
    "Mono8": np.dtype(np.uint8),
    "Mono10": np.dtype("<u2"),
    "Mono12": np.dtype("<u2"),
    "Mono16": np.dtype("<u2"),
}


class AravisCamera(Camera):
    """A GenICam camera through Aravis (see module docstring).

    Args:
        name: our name for the camera (``cam0``), used in errors and topics.
        address: IP address to open directly; or ``device_id``; or ``serial`` alone.
        serial, vendor, model: what the device must report (each checked when given).
        pixel_format: ``Mono8`` (uint8 frames) or ``Mono10/12/16`` (uint16 frames).
        n_buffers: size of the stream's buffer pool.
    """

    def __init__(
        self,
        name: str,
        *,
        address: str | None = None,
        device_id: str | None = None,
        serial: str | None = None,
        vendor: str | None = None,
        model: str | None = None,
        pixel_format: str = "Mono8",
        n_buffers: int = 8,
        settings: CameraSettings | None = None,
    ) -> None:
        super().__init__(name, settings)
        if not (address or device_id or serial):
            raise ValueError(f"camera {name}: give an address, a device_id or a serial to open")
        if pixel_format not in _PIXEL_FORMATS:
            raise ValueError(
                f"camera {name}: pixel_format expected one of {sorted(_PIXEL_FORMATS)}, got {pixel_format!r}"
            )
        if n_buffers < 2:
            raise ValueError(f"camera {name}: n_buffers must be >= 2, got {n_buffers}")
        self.address, self.device_id, self.serial = address, device_id, serial
        self.expected_vendor, self.expected_model = vendor, model
        self.pixel_format = pixel_format
        self.n_buffers = n_buffers
        self._cam: Any = None
        self._dev: Any = None
        self._stream: Any = None
        self._layout: _Layout | None = None
        self._unwrap = FrameIdUnwrapper()
        self._control_lost = threading.Event()
        self._signal_id: int | None = None
        self._final_stats: dict[str, int] = {}
        self._pool = FramePool()  # frames copied out of Aravis's buffers, reused once released

    @property
    def device_label(self) -> str:
        where = self.address or self.device_id or self.serial
        return f"camera {self.name} ({where})"

    # ------------------------------------------------------------------ helpers
    def _gerror(self, err: Exception, doing: str) -> DeviceError:
        arv = aravis()
        code = getattr(err, "code", None)  # a GLib.Error has code and message; others neither
        message = getattr(err, "message", None) or str(err)
        if code in (int(arv.DeviceError.NOT_CONNECTED), int(arv.DeviceError.NOT_FOUND)):
            return DisconnectedError(self.device_label, f"{doing}: {message}")
        if code == int(arv.DeviceError.TIMEOUT) or "timeout" in message.lower():
            return DeviceTimeoutError(self.device_label, f"{doing}: {message}")
        return ProtocolError(self.device_label, f"{doing}: {message}")

    def _call(self, doing: str, fn: Callable[..., Any], *args: Any) -> Any:
        from gi.repository import GLib

        try:
            return fn(*args)
        except GLib.Error as err:
            raise self._gerror(err, doing) from err

    def _has(self, feature: str) -> bool:
        return self._dev.get_feature(feature) is not None

    def _is_float(self, feature: str) -> bool:
        node = self._dev.get_feature(feature)
        return node is not None and isinstance(node, aravis().GcFloat)

    def _write(self, feature: str, value: object) -> None:
        dev = self._dev
        if isinstance(value, bool):
            self._call(f"set {feature}", dev.set_boolean_feature_value, feature, value)
        elif isinstance(value, str):
            self._call(f"set {feature}", dev.set_string_feature_value, feature, value)
        elif isinstance(value, int):
            self._call(f"set {feature}", dev.set_integer_feature_value, feature, value)
        else:
            self._call(f"set {feature}", dev.set_float_feature_value, feature, float(value))

    def _int_bounds(self, feature: str) -> tuple[int, int]:
        low, high = self._call(f"read {feature} bounds", self._dev.get_integer_feature_bounds, feature)
        return int(low), int(high)

    def _float_bounds(self, feature: str) -> tuple[float, float]:
        low, high = self._call(f"read {feature} bounds", self._dev.get_float_feature_bounds, feature)
        return float(low), float(high)

    def _check_in(self, what: str, value: float, low: float, high: float, unit: str) -> None:
        if not (low <= value <= high):
            raise LimitError(self.device_label, f"{what} {value:g} {unit} outside [{low:g}, {high:g}] {unit}")

    # ------------------------------------------------------------------ Camera hooks
    def _do_open(self) -> tuple[CameraInfo, tuple[int, int]]:
        arv = aravis()
        target = self.address or self.device_id
        if target is None:
            cameras = list_cameras()
            found = [c for c in cameras if c.serial == self.serial]
            if not found:
                raise DisconnectedError(
                    self.device_label,
                    f"no camera with serial {self.serial!r} discovered (found: {_names(cameras)})",
                )
            target = found[0].device_id
        self._cam = self._call("open", arv.Camera.new, target)
        self._dev = self._cam.get_device()
        try:
            cam = self._cam
            info = CameraInfo(
                vendor=self._call("read DeviceVendorName", cam.get_vendor_name) or "",
                model=self._call("read DeviceModelName", cam.get_model_name) or "",
                serial=self._call("read DeviceSerialNumber", cam.get_device_serial_number) or "",
                protocol="GigEVision"
                if self._cam.is_gv_device()
                else ("USB3Vision" if self._cam.is_uv_device() else "other"),
                address=target,
                device_id=self._call("read DeviceID", cam.get_device_id) or "",
            )
            for field, expected in (
                ("serial", self.serial),
                ("vendor", self.expected_vendor),
                ("model", self.expected_model),
            ):
                actual = getattr(info, field)
                if expected is not None and actual != expected:
                    raise WrongDeviceError(
                        self.device_label,
                        f"{field} is {actual!r}, expected {expected!r} (device {info.vendor} {info.model} "
                        f"serial {info.serial})",
                    )
            sensor = self._call("read SensorWidth/Height", cam.get_sensor_size)
            size = (int(sensor[0]), int(sensor[1]))
            if self.pixel_format not in (self._cam.dup_available_pixel_formats_as_strings() or []):
                raise LimitError(self.device_label, f"pixel format {self.pixel_format} not offered")
            self._call("set PixelFormat", self._cam.set_pixel_format_from_string, self.pixel_format)
            self._control_lost.clear()
            # ArvDevice emits it for GigE (heartbeat failure) and USB3 (unplugged) alike.
            self._signal_id = self._dev.connect("control-lost", lambda *_: self._control_lost.set())
        except BaseException:
            self._release()
            raise
        log.info(
            "%s: opened %s %s serial %s over %s",
            self.device_label,
            info.vendor,
            info.model,
            info.serial,
            info.protocol,
        )
        return info, size

    def _release(self) -> None:
        if self._signal_id is not None and self._dev is not None:
            self._dev.disconnect(self._signal_id)
        self._signal_id = None
        self._stream = None
        self._dev = None
        self._cam = None

    def _do_close(self) -> None:
        # A deactivation that failed (or never ran) may leave the camera streaming to us, and
        # Python may keep this object (and its GigE heartbeat) alive for a while: stop the
        # acquisition and leave control explicitly, so that the next client gets frames at once.
        if self._cam is not None and not self._control_lost.is_set():
            if self._stream is not None:
                try:
                    self._cam.stop_acquisition()
                except Exception as err:  # noqa: BLE001 - closing anyway; say what was left
                    log.warning("%s: stop acquisition on close failed: %s", self.device_label, err)
            if self._cam.is_gv_device():
                try:
                    self._dev.leave_control()
                except Exception as err:  # noqa: BLE001 - the heartbeat lapses on its own
                    log.warning("%s: leaving control on close failed: %s", self.device_label, err)
        self._release()

    def _do_apply(self, settings: CameraSettings, changed: frozenset[str]) -> None:
        if changed & {"roi", "binning"}:
            self._apply_region(settings)
        if "exposure" in changed:
            self._auto_off("ExposureAuto")  # FLIR ships with auto exposure on; it would override us
            feature = exposure_feature(self._is_float)
            us = settings.exposure * 1e6
            self._check_in("exposure", us, *self._float_bounds(feature), "us")
            self._write(feature, us)
        if "gain" in changed:
            self._auto_off("GainAuto")
            if self._is_float("Gain"):
                self._check_in("gain", settings.gain, *self._float_bounds("Gain"), "dB")
                self._write("Gain", settings.gain)
            elif self._has("GainRaw"):
                raw = round(settings.gain)
                self._check_in("gain", raw, *self._int_bounds("GainRaw"), "(GainRaw)")
                self._write("GainRaw", int(raw))
            elif settings.gain != 0.0:
                raise LimitError(self.device_label, "no Gain/GainRaw feature")
        if "trigger" in changed:
            self._apply_trigger(settings.trigger)
        # The maximum rate depends on the ROI height (CCD readout): re-check after ROI changes.
        if changed & {"frame_rate", "trigger", "roi", "binning"} and settings.trigger is TriggerMode.FREE_RUN:
            plan = frame_rate_plan(self.info.vendor, settings.frame_rate, self._has)
            low, high = self._float_bounds(plan[-1][0])
            if not low <= settings.frame_rate <= high:
                raise LimitError(
                    self.device_label,
                    f"frame rate {settings.frame_rate:g} Hz outside [{low:g}, {high:g}] Hz at this ROI "
                    "(a smaller ROI height or vertical binning raises the maximum)",
                )
            for feature, value in plan:
                self._write(feature, value)

    def _apply_region(self, settings: CameraSettings) -> None:
        bh, bv = settings.binning
        if (bh, bv) != (1, 1) or self._has("BinningHorizontal"):
            if not self._has("BinningHorizontal"):
                raise LimitError(self.device_label, "binning is not available on this camera")
            for feature, value in (("BinningHorizontal", bh), ("BinningVertical", bv)):
                self._check_in(feature, value, *self._int_bounds(feature), "")
                self._write(feature, value)
        width, height = self.sensor_size
        roi = settings.roi or Roi(0, 0, width // bh * bh, height // bv * bv)
        x, y, w, h = roi.x // bh, roi.y // bv, roi.width // bh, roi.height // bv
        if roi.x % bh or roi.y % bv:
            raise LimitError(self.device_label, f"ROI origin ({roi.x}, {roi.y}) not a multiple of binning")
        self._write("OffsetX", 0)
        self._write("OffsetY", 0)
        # Sizes before offsets: the offset bounds depend on the size (and vice versa).
        for feature, value in (("Width", w), ("Height", h), ("OffsetX", x), ("OffsetY", y)):
            self._write_checked_int(feature, value)
        self._layout = _Layout(w, h, _PIXEL_FORMATS[self.pixel_format], (bh, bv))

    def _auto_off(self, feature: str) -> None:
        if self._has(feature) and self._dev.get_string_feature_value(feature) != "Off":
            self._write(feature, "Off")

    def _write_checked_int(self, feature: str, value: int) -> None:
        self._check_in(feature, value, *self._int_bounds(feature), "px (binned)")
        step = int(self._call(f"read {feature} increment", self._dev.get_integer_feature_increment, feature))
        if step > 1 and value % step:
            raise LimitError(self.device_label, f"{feature} {value} (binned) is not a multiple of {step}")
        self._write(feature, value)

    def _apply_trigger(self, mode: TriggerMode) -> None:
        if mode is TriggerMode.FREE_RUN:
            self._call("clear triggers", self._cam.clear_triggers)
            return
        source = "Software" if mode is TriggerMode.SOFTWARE else f"Line{mode.value[-1]}"
        available = self._cam.dup_available_trigger_sources() or []
        if source not in available:
            raise LimitError(self.device_label, f"trigger source {source} not offered (has {available})")
        self._call(f"set trigger {source}", self._cam.set_trigger, source)

    def _do_activate(self) -> None:
        arv = aravis()
        if self._cam.is_gv_device():
            try:
                self._cam.gv_auto_packet_size()  # largest packet the path carries (jumbo frames)
            except Exception as err:  # noqa: BLE001 - best effort; the default size works
                log.warning("%s: packet size negotiation failed: %s", self.device_label, err)
        self._call("set AcquisitionMode", self._cam.set_acquisition_mode, arv.AcquisitionMode.CONTINUOUS)
        payload = int(self._call("read payload size", self._cam.get_payload))
        stream = self._call("create stream", self._cam.create_stream, None, None)
        if stream is None:
            raise ProtocolError(self.device_label, "could not create a stream")
        for _ in range(self.n_buffers):
            stream.push_buffer(arv.Buffer.new_allocate(payload))
        self._stream = stream
        self._unwrap.reset()
        self._call("start acquisition", self._cam.start_acquisition)

    def _do_deactivate(self) -> None:
        if self._cam is not None and not self._control_lost.is_set():
            try:
                self._call("stop acquisition", self._cam.stop_acquisition)
            except DisconnectedError:
                pass  # it is gone already; nothing to stop
        if self._stream is not None:
            self._final_stats = self.stream_statistics()
        self._stream = None  # frees the stream thread and its buffers

    def _do_trigger(self) -> None:
        self._call("software trigger", self._cam.software_trigger)

    def _do_acquire(self, timeout: float) -> Frame | None:
        if self._control_lost.is_set():
            raise DisconnectedError(self.device_label, "control link lost (no heartbeat reply)")
        stream, layout = self._stream, self._layout
        if stream is None or layout is None:
            time.sleep(timeout)
            return None
        buffer = stream.timeout_pop_buffer(max(1, int(timeout * 1e6)))
        if buffer is None:
            return None
        try:
            arv = aravis()
            frame_id = self._unwrap(int(buffer.get_frame_id()))
            if buffer.get_status() != arv.BufferStatus.SUCCESS:
                log.debug("%s: frame %d lost: %s", self.device_label, frame_id, buffer.get_status())
                self._report_lost(1, frame_id)
                return None
            width, height = int(buffer.get_image_width()), int(buffer.get_image_height())
            data = buffer.get_data()
            need = width * height * layout.dtype.itemsize
            if len(data) < need:
                self._report_lost(1, frame_id)
                return None
            image = np.frombuffer(data, dtype=layout.dtype, count=width * height).reshape(height, width)
            bh, bv = layout.binning
            return Frame(
                image=self._pool.copy(image),
                frame_id=frame_id,
                device_timestamp_ns=int(buffer.get_timestamp()),
                host_timestamp=time.monotonic(),
                offset=(int(buffer.get_image_x()) * bh, int(buffer.get_image_y()) * bv),
                binning=(bh, bv),
            )
        finally:
            stream.push_buffer(buffer)

    def stream_statistics(self) -> dict[str, int]:
        """Aravis's counters of the current stream (completed, failures, underruns, ...), or
        of the last one once acquisition stopped."""
        stream = self._stream
        if stream is None:
            return dict(self._final_stats)
        return {name: int(stream.get_info_uint64_by_name(name)) for name in _STREAM_COUNTERS}


_STREAM_COUNTERS = (
    "n_completed_buffers",
    "n_failures",
    "n_underruns",
    "n_timeouts",
    "n_missing_frames",
    "n_size_mismatch_errors",
    "n_missing_packets",
    "n_resent_packets",
)


def _names(items: Iterable[CameraInfo]) -> str:
    return ", ".join(f"{c.vendor} {c.model} {c.serial} ({c.address})" for c in items) or "none"
