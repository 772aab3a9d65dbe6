"""A simulated camera: renders the simulated world through the :class:`drivers.camera.Camera`
interface, so the daemon cannot tell it from the Aravis driver.

``SimCamera(name, poses, camera_model)``:

* ``poses()`` returns the world's cylinders (stage frame, m) at the moment of exposure; it is
  called from the camera's acquisition thread, so it must be thread-safe (the simulated world's
  lazily evaluated axes are). ``poses_at(t)``, if given, is used instead for software-triggered
  exposures: the world at ``t`` (``clock()`` s), the instant of the trigger.
* ``camera_model`` (:class:`daemon.vision.camera_model.CameraModel`) gives the sensor size and
  the stage-to-pixel map; ``render`` is a :class:`RenderBackend` and defaults to
  :func:`sim_backends.render.render` with ``params``. A plain function
  ``render(cylinders, camera_model, roi, rng) -> (H, W) uint8/uint16`` is one when wrapped in
  :class:`FunctionRenderer`; a :class:`sim_backends.render_worker.ProcessRenderer` is one as it is.
* Free-run: one frame every ``1 / frame_rate`` s of real time (the acquisition thread sleeps;
  if rendering falls behind by more than a period the schedule restarts from now: the camera
  runs slower rather than bursting). With ``frame_epoch`` the exposures lie on the grid
  ``frame_epoch + k / frame_rate`` instead (late frames skip grid points), so cameras sharing
  an epoch expose together, as if on one trigger line. Software trigger: one exposure per
  :meth:`trigger`, at the instant of the trigger (``clock()`` when :meth:`trigger` was called;
  with ``poses_at`` the world is taken at that instant even if the acquisition thread wakes
  later). Triggers that arrive while a frame is still rendering are not queued: the next frame
  exposes at the newest one and the skipped exposures consume frame ids (dropped frames), as a
  real sensor ignores triggers during readout. Trigger lines do not exist here (LimitError).
* ``device_timestamp_ns`` is ``clock()`` (the world's clock, s) in ns at exposure; frame ids
  count every exposure, so frames lost to a fault knob show up as id gaps (dropped frames).
* Exposure and gain scale the rendered grey levels by ``exposure / reference_exposure`` and
  ``10^(gain_dB / 20)`` (clipped to the output depth; noise is scaled with the levels, a
  simplification). Binning averages blocks of the rendered ROI (levels stay comparable), unless
  the backend bins natively (its ``renders_binned``, e.g. a ``ProcessRenderer``'s) and the
  binning is square: then it is called with ``binning=`` and returns the binned image.

Fault knobs (change any time): ``stall`` (exposures go on, nothing is delivered: grab times
out, recovery shows as dropped frames), :meth:`drop_next` (the next n frames are lost in
transport), ``drop_probability`` (seeded random losses), ``drop_every`` (n: every frame whose
id is a multiple of n is lost), ``frozen`` (the sensor delivers the
last image again and again, with new ids and timestamps), ``fail_with`` (acquisition fails
with that DeviceError, e.g. a DisconnectedError for an unplugged camera, and so does every
reopen while it is set: the base class's recovery gets frames again once it is cleared).

Recovery: every open (``configure()`` and each reopen) calls the backend's ``start()``, so the
reopen that follows a rendering error respawns a render worker that died (killed, crashed).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from daemon.geometry.types import Cylinder
from daemon.vision.camera_model import CameraModel
from drivers.camera import Camera, CameraInfo, CameraSettings, Frame, Roi, TriggerMode
from drivers.errors import DeviceError, LimitError


class RenderFn(Protocol):
    def __call__(
        self,
        cylinders: Sequence[Cylinder],
        camera_model: CameraModel,
        roi: tuple[int, int, int, int],
        rng: np.random.Generator,
    ) -> np.ndarray: ...


class RenderBackend(Protocol):
    """What a :class:`SimCamera` renders with (declared, never probed)."""

    @property
    def renders_binned(self) -> bool:
        """Whether a square ``binning=(b, b)`` is rendered natively (the binned image comes
        back); False: only ``(1, 1)`` is asked for and the camera averages blocks itself."""
        ...

    def start(self) -> None:
        """Make the backend ready (a render worker: spawned, or respawned if it died). Called
        on every open of the camera; raising makes the open fail."""
        ...

    def __call__(
        self,
        cylinders: Sequence[Cylinder],
        camera_model: CameraModel,
        roi: tuple[int, int, int, int],
        rng: np.random.Generator,
        binning: tuple[int, int] = (1, 1),
    ) -> np.ndarray: ...


@dataclass(frozen=True)
class FunctionRenderer:
    """A :class:`RenderBackend` around a plain render function run in the camera's thread:
    nothing to start, no native binning."""

    fn: RenderFn
    renders_binned = False

    def start(self) -> None:
        pass  # an in-process function is always ready

    def __call__(
        self,
        cylinders: Sequence[Cylinder],
        camera_model: CameraModel,
        roi: tuple[int, int, int, int],
        rng: np.random.Generator,
        binning: tuple[int, int] = (1, 1),
    ) -> np.ndarray:
        if binning != (1, 1):
            raise ValueError(f"a render function renders unbinned images only, asked for binning {binning}")
        return self.fn(cylinders, camera_model, roi, rng)


def default_render(params: object | None = None) -> FunctionRenderer:
    """The vision task's exact renderer with fixed ``RenderParams``."""
    from sim_backends.render import render

    def _render(cylinders, camera_model, roi, rng):  # type: ignore[no-untyped-def]
        return render(cylinders, camera_model, roi, rng, params)  # type: ignore[arg-type]

    return FunctionRenderer(_render)


class SimCamera(Camera):
    def __init__(
        self,
        name: str,
        poses: Callable[[], Sequence[Cylinder]],
        camera_model: CameraModel,
        *,
        render: RenderBackend | None = None,
        params: object | None = None,
        reference_exposure: float = 5e-3,
        seed: int = 0,
        clock: Callable[[], float] = time.monotonic,
        serial: str | None = None,
        settings: CameraSettings | None = None,
        frame_epoch: float | None = None,
        poses_at: Callable[[float], Sequence[Cylinder]] | None = None,
    ) -> None:
        super().__init__(name, settings)
        #: Free-run on the grid ``frame_epoch + k / frame_rate`` (time.monotonic() s): cameras
        #: given the same epoch expose together, as on a shared trigger line. None: own phase.
        self.frame_epoch = frame_epoch
        if not reference_exposure > 0:
            raise ValueError(f"reference_exposure: expected > 0 s, got {reference_exposure!r}")
        self.poses = poses
        self.poses_at = poses_at
        self.camera_model = camera_model
        self.render: RenderBackend = render if render is not None else default_render(params)
        self._compiled_renderer = render is None  # ours has numba kernels worth warming up
        self.reference_exposure = float(reference_exposure)
        self.clock = clock
        self.serial = serial or f"SIM-{name}"
        self._rng = np.random.default_rng(seed)
        self._knob_rng = np.random.default_rng(seed + 1)
        self._exposures = 0  # frame counter of the "sensor"
        self._next_due = 0.0
        self._trigger_stamps: deque[float] = deque()  # clock() s of triggers not yet exposed
        self._trigger_event = threading.Event()
        self._last_image: np.ndarray | None = None
        self._last_image_key: object = None
        # Fault knobs.
        self.stall = False
        self.frozen = False
        self.drop_probability = 0.0
        self.drop_every = 0
        self.fail_with: DeviceError | None = None
        self._drop_pending = 0
        self._knob_lock = threading.Lock()

    @property
    def device_label(self) -> str:
        return f"sim camera {self.name}"

    def drop_next(self, n: int = 1) -> None:
        """Lose the next ``n`` frames in transport (they show as dropped frames)."""
        if n < 0:
            raise ValueError(f"drop_next: expected n >= 0, got {n}")
        with self._knob_lock:
            self._drop_pending += n

    # ------------------------------------------------------------------ Camera hooks
    def _do_open(self) -> tuple[CameraInfo, tuple[int, int]]:
        if self.fail_with is not None:
            raise self.fail_with  # an unplugged camera does not open either
        info = CameraInfo("microrig", "SimCamera", self.serial, "sim", self.name, f"sim-{self.name}")
        try:
            self.render.start()  # a render worker: (re)spawned here
        except Exception as err:  # noqa: BLE001 - a worker that will not start is a device fault
            raise DeviceError(self.device_label, f"render worker did not start: {err!r}") from err
        if self._compiled_renderer:
            self._warm_up()
        return info, (int(self.camera_model.width), int(self.camera_model.height))

    def _warm_up(self) -> None:
        """Render one tiny frame so the renderer's compiled kernels are built while the camera is
        being configured, not during the first grab (a cold numba cache takes seconds, longer
        than a grab timeout). A throwaway generator keeps the seeded noise sequence unchanged;
        a failure here is left to surface as the fault of the first real frame."""
        try:
            self.render(list(self.poses()), self.camera_model, (0, 0, 16, 16), np.random.default_rng(0))
        except Exception:  # noqa: BLE001, S110 - see the docstring: the first frame reports it
            pass

    def _do_close(self) -> None:
        pass

    def _do_apply(self, settings: CameraSettings, changed: frozenset[str]) -> None:
        if settings.trigger not in (TriggerMode.FREE_RUN, TriggerMode.SOFTWARE):
            raise LimitError(
                self.device_label, f"no trigger line on a simulated camera ({settings.trigger.value})"
            )
        if "frame_rate" in changed or "trigger" in changed:
            self._next_due = self._first_due(settings)

    def _first_due(self, settings: CameraSettings) -> float:
        now = time.monotonic()
        if self.frame_epoch is None:
            return now
        period = 1.0 / settings.frame_rate
        return self.frame_epoch + math.ceil((now - self.frame_epoch) / period) * period

    def _do_activate(self) -> None:
        self._next_due = self._first_due(self.settings)
        with self._knob_lock:
            self._trigger_stamps.clear()
            self._trigger_event.clear()

    def _do_deactivate(self) -> None:
        pass

    def _do_trigger(self) -> None:
        with self._knob_lock:
            self._trigger_stamps.append(self.clock())
            self._trigger_event.set()

    def _do_acquire(self, timeout: float) -> Frame | None:
        if self.fail_with is not None:
            raise self.fail_with
        settings = self.settings
        if settings.trigger is TriggerMode.SOFTWARE:
            if not self._trigger_event.wait(timeout):
                return None
            with self._knob_lock:
                stamps = list(self._trigger_stamps)
                self._trigger_stamps.clear()
                self._trigger_event.clear()
            if not stamps:
                return None
            self._exposures += len(stamps) - 1  # triggers during the last readout: ids skipped
            return self._expose(self.settings, stamps[-1])
        else:
            period = 1.0 / settings.frame_rate
            wait = self._next_due - time.monotonic()
            if wait > timeout:
                time.sleep(timeout)
                return None
            if wait > 0:
                time.sleep(wait)
            now = time.monotonic()
            if self.frame_epoch is not None:  # the next grid point (a late frame skips slots)
                slots = math.floor((now - self.frame_epoch) / period) + 1
                self._next_due = self.frame_epoch + slots * period
            else:
                self._next_due = self._next_due + period if now - self._next_due < period else now + period
        return self._expose(self.settings)  # as they are now, after the wait

    def _expose(self, settings: CameraSettings, at: float | None = None) -> Frame | None:
        """One exposure now, or at ``at`` (``clock()`` s, a software trigger's instant)."""
        self._exposures += 1
        frame_id = self._exposures
        stamp_ns = int(round((self.clock() if at is None else at) * 1e9))
        with self._knob_lock:
            lost = self.stall or self._drop_pending > 0
            if self._drop_pending > 0 and not self.stall:
                self._drop_pending -= 1
        if not lost and self.drop_every > 0:
            lost = frame_id % self.drop_every == 0
        if not lost and self.drop_probability > 0.0:
            lost = bool(self._knob_rng.random() < self.drop_probability)
        if lost:
            return None  # the id is consumed: the next frame shows the gap
        roi = self.effective_roi()
        if self.frozen and self._last_image is not None and self._last_image_key == (roi, settings.binning):
            image = self._last_image.copy()  # each frame owns its pixels
        else:
            image = self._render(roi, settings, at)
            self._last_image = image
            self._last_image_key = (roi, settings.binning)
        return Frame(
            image=image,
            frame_id=frame_id,
            device_timestamp_ns=max(stamp_ns, 0),
            host_timestamp=time.monotonic(),
            offset=(roi.x, roi.y),
            binning=settings.binning,
        )

    def _render(self, roi: Roi, settings: CameraSettings, at: float | None) -> np.ndarray:
        box = (roi.x, roi.y, roi.width, roi.height)
        bh, bv = settings.binning
        # A backend that bins natively makes the binned image directly (square binning only).
        native = self.render.renders_binned and bh == bv
        shape = (roi.height // bv, roi.width // bh) if native else (roi.height, roi.width)
        try:
            use_at = at is not None and self.poses_at is not None
            cylinders = list(self.poses_at(at) if use_at else self.poses())  # type: ignore[misc, arg-type]
            binning = (bh, bv) if native else (1, 1)
            image = np.asarray(self.render(cylinders, self.camera_model, box, self._rng, binning=binning))
        except DeviceError:
            raise
        except Exception as err:  # noqa: BLE001 - a broken world must surface as a camera fault
            raise DeviceError(self.device_label, f"rendering failed: {err!r}") from err
        if image.shape != shape or image.dtype not in (np.uint8, np.uint16):
            raise DeviceError(
                self.device_label,
                f"renderer returned {image.dtype} {image.shape}, expected uint8/uint16 {shape}",
            )
        dtype = image.dtype
        top = float(np.iinfo(dtype).max)
        scale = (settings.exposure / self.reference_exposure) * 10.0 ** (settings.gain / 20.0)
        if native:
            bh, bv = 1, 1  # already binned
        if scale != 1.0 or (bh, bv) != (1, 1):
            work = image.astype(np.float32)
            if (bh, bv) != (1, 1):
                h, w = roi.height // bv, roi.width // bh
                work = work[: h * bv, : w * bh].reshape(h, bv, w, bh).mean(axis=(1, 3))
            if scale != 1.0:
                work *= scale
            image = np.clip(np.rint(work), 0.0, top).astype(dtype)
        return image
