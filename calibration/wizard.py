"""The calibration wizard as a library over the driver interfaces.

Steps (each reports progress and quality through a :class:`Ui`):

1. **Cameras**: each camera delivers an image; exposure (no clipping, enough contrast) and a
   focus measure (the fitted edge blur of the tracked part) are checked.
2. **Grid**: the linear axes that move the tracked part (default ``bx, by, bz``: the upper arm
   moving body b) visit a 3-D grid around the start position, every point approached from the
   same side (backlash); at each point the part's end-disk centre is tracked in every view.
   Every target is checked against the axes' configured soft limits before anything moves.
3. **Fit** per camera ``e = J q + c`` with outlier rejection (:mod:`calibration.fit`); shown:
   residuals, pixel size per axis, roll, angle between the views, stage skew.
4. **Rotation axes** (optional): each configured rotary axis turns through a few angles while
   the other part is tracked in 3-D; the axis is located from the poses.
5. The result is refused (:class:`CalibrationRefusedError`, naming the camera/axis and why) when
   a fit is poor; otherwise it is returned for saving.

Any exception, including KeyboardInterrupt, stops every axis before it propagates; at the end
the axes return to where they started.
"""

from __future__ import annotations

import datetime as dt
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from calibration.fit import (
    CalibrationFitError,
    JacobianFit,
    RotationAxisFit,
    camera_roll,
    describe,
    fit_jacobian,
    fit_rotation_axis,
    pixel_size_along_axes,
)
from daemon.vision.calibration_file import (
    Calibration,
    CameraCalibration,
    RotationAxisCalibration,
)
from daemon.vision.camera_model import CameraModel
from daemon.vision.coarse import coarse_search
from daemon.vision.extract import Prior, refine
from daemon.vision.reconstruct import triangulate
from daemon.vision.tracker import StereoTracker
from daemon.vision.types import CylinderObservation, VisionRejectedError
from drivers.camera import Camera, Frame, TriggerMode
from drivers.stage import StageController


class CalibrationRefusedError(Exception):
    """The calibration is not good enough to save; the message names the camera/axis and why."""


class Ui(Protocol):
    def info(self, message: str) -> None: ...
    def progress(self, done: int, total: int, message: str) -> None: ...
    def confirm(self, question: str) -> bool: ...


class SilentUi:
    """Answers yes, prints nothing (library use, tests)."""

    def __init__(self) -> None:
        self.messages: list[str] = []

    def info(self, message: str) -> None:
        self.messages.append(message)

    def progress(self, done: int, total: int, message: str) -> None:
        pass

    def confirm(self, question: str) -> bool:
        return True


@dataclass(frozen=True)
class WizardSettings:
    """What the wizard moves and how much it accepts.

    Attributes:
        linear_axes: the rig axes that move the tracked part along stage x, y, z.
        point_at_zero: rig-frame position (m) of the tracked end-disk centre with those axes at
            0 (from the rig's kinematics), so the fitted c is in the rig frame.
        half_span: the grid spans +-half_span (m) around the start on every axis.
        points_per_axis: grid points per axis (5 -> 125 positions).
        backlash_approach: every grid point is approached from -approach on all axes (m).
        diameter: of the tracked part (m).
        expected_angles: per camera, the image direction from the part's free end into its body
            (rad) (b hangs from above: -pi/2 with v downward).
        max_residual_px / max_max_residual_px: refuse a camera whose fit is worse.
        min_fraction: refuse when fewer grid points were tracked in a camera.
        rotary: rotary axis name -> angles (rad, absolute) to visit for locating it.
        rotation_part / rotation_part_angles: the part the rotary axes turn (a on the lower
            arm) and its image direction per camera (a stands up from below: +pi/2).
        max_rotation_residual: refuse a rotation axis fit worse than this (m).
        move_timeout: s per move.
        frame_timeout: s to wait for one camera's next frame; a camera whose acquisition
            ended raises at once, so this only bounds a slow one (a loaded PC, a first render).
    """

    linear_axes: tuple[str, str, str] = ("bx", "by", "bz")
    point_at_zero: tuple[float, float, float] = (0.0, 0.0, 0.0)
    half_span: float = 100e-6
    points_per_axis: int = 5
    backlash_approach: float = 10e-6
    diameter: float = 985e-6
    expected_angles: Mapping[str, float] = field(default_factory=dict)
    max_residual_px: float = 0.15
    max_max_residual_px: float = 0.6
    min_fraction: float = 0.8
    rotary: Mapping[str, Sequence[float]] = field(default_factory=dict)
    rotation_part: str = "a"
    rotation_part_angles: Mapping[str, float] = field(default_factory=dict)
    max_rotation_residual: float = 2e-6
    move_timeout: float = 30.0
    frame_timeout: float = 30.0
    max_exposure_fraction_saturated: float = 0.001
    max_blur_px: float = 4.0


@dataclass(frozen=True)
class CameraCheck:
    name: str
    mean_level: float  #: fraction of full scale
    saturated: float  #: fraction of pixels at full scale
    contrast: float  #: part-to-field step, fraction of full scale
    blur_px: float  #: focus measure: fitted edge sigma of the part
    width_px: float  #: apparent part width
    problems: tuple[str, ...]


class GridInterruptedError(RuntimeError):
    """The grid stopped at an error (a device fault, a lost part...); every axis was stopped.
    ``samples`` holds the points measured before it, so that they are not lost."""

    def __init__(self, samples: list[GridSample], planned: int, cause: BaseException) -> None:
        super().__init__(f"grid stopped at point {len(samples) + 1} of {planned}: {cause}")
        self.samples = samples
        self.planned = planned
        self.cause = cause


@dataclass
class GridSample:
    q: np.ndarray  #: stage position (rig frame), m
    observations: dict[str, CylinderObservation | None]


@dataclass
class CalibrationResult:
    calibration: Calibration
    fits: dict[str, JacobianFit]
    samples: list[GridSample]
    checks: list[CameraCheck]
    rotation_fits: dict[str, RotationAxisFit]
    summary: list[str]


@dataclass(frozen=True)
class DriftReport:
    """An existing calibration against fresh measurements."""

    per_camera_rms_px: dict[str, float]
    per_camera_max_px: dict[str, float]
    position_rms_m: float
    position_max_m: float
    ok: bool
    lines: tuple[str, ...]


def _full_scale(image: np.ndarray) -> float:
    """255 for 8-bit images; for 16-bit ones the smallest 2^b - 1 (b = 10..16) above the data."""
    if image.dtype == np.uint8:
        return 255.0
    top = int(image.max())
    return float(next((2**b - 1 for b in (10, 12, 14, 16) if top <= 2**b - 1), 65535))


class Wizard:
    """Drives the stages and cameras of one rig through a calibration."""

    def __init__(
        self,
        stages: Mapping[str, StageController],
        cameras: Mapping[str, Camera],
        settings: WizardSettings | None = None,
        ui: Ui | None = None,
        rig_name: str = "rig",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.stages = dict(stages)
        self.cameras = dict(cameras)
        self.settings = settings or WizardSettings()
        self.ui = ui or SilentUi()
        self.rig_name = rig_name
        self.clock = clock
        self._axis_owner: dict[str, StageController] = {}
        for ctrl in self.stages.values():
            for name in ctrl.axes:
                self._axis_owner[name] = ctrl
        for name in (*self.settings.linear_axes, *self.settings.rotary):
            if name not in self._axis_owner:
                raise ValueError(f"axis {name!r}: no configured stage controller has it")
        if len(self.cameras) < 2:
            raise ValueError(f"calibration needs two or more cameras, got {len(self.cameras)}")

    # ------------------------------------------------------------------ motion
    def _positions(self, names: Sequence[str]) -> np.ndarray:
        out = []
        for name in names:
            st = self._axis_owner[name].state()
            if st.fault is not None:
                raise st.fault
            out.append(st.axes[name].position)
        return np.array(out, dtype=float)

    def _check_limits(self, targets: Mapping[str, float]) -> None:
        for name, value in targets.items():
            cfg = self._axis_owner[name].axes[name]
            if not cfg.soft_min <= value <= cfg.soft_max:
                raise CalibrationRefusedError(
                    f"axis {name}: target {value * 1e6:.1f} um/urad is outside its soft limits "
                    f"[{cfg.soft_min * 1e6:.1f}, {cfg.soft_max * 1e6:.1f}]; move the part nearer the middle "
                    "of its travel or shrink the grid"
                )

    def _move(self, targets: Mapping[str, float]) -> None:
        self._check_limits(targets)
        by_ctrl: dict[int, tuple[StageController, dict[str, float]]] = {}
        for name, value in targets.items():
            ctrl = self._axis_owner[name]
            by_ctrl.setdefault(id(ctrl), (ctrl, {}))[1][name] = float(value)
        for ctrl, t in by_ctrl.values():
            ctrl.move_to(t)
        for ctrl, _ in by_ctrl.values():
            ctrl.wait_until_idle(self.settings.move_timeout)

    def stop_all(self) -> None:
        for ctrl in self.stages.values():
            try:
                ctrl.stop()
            except Exception:  # noqa: BLE001 - every controller must get its stop
                pass

    # ------------------------------------------------------------------ frames
    def _frames(self) -> dict[str, Frame]:
        """A fresh frame from every camera, exposed after the call started."""
        t0 = time.monotonic()
        out = {}
        for name, cam in self.cameras.items():
            if cam.settings.trigger is TriggerMode.SOFTWARE:
                cam.trigger()
                out[name] = cam.grab(self.settings.frame_timeout)
            else:
                for _ in range(20):
                    f = cam.grab(self.settings.frame_timeout)
                    if f.host_timestamp >= t0:
                        break
                out[name] = f
        for name, f in out.items():
            if tuple(f.binning) != (1, 1):
                raise CalibrationRefusedError(
                    f"camera {name}: binned frames ({f.binning}); calibrate unbinned"
                )
        return out

    # ------------------------------------------------------------------ steps
    def check_cameras(self) -> list[CameraCheck]:
        s = self.settings
        checks = []
        frames = self._frames()
        for name, frame in frames.items():
            img = frame.image
            full = _full_scale(img)
            problems = []
            mean = float(img.mean()) / full
            sat = float(np.mean(img >= full))
            if sat > s.max_exposure_fraction_saturated:
                problems.append(f"{100 * sat:.2f} % of the pixels are saturated: shorten the exposure")
            if mean < 0.25:
                problems.append(
                    f"the field is dark ({100 * mean:.0f} % of full scale): lengthen the exposure"
                )
            blur = width = contrast = float("nan")
            cands = coarse_search(img, offset=frame.offset, expected_angle=s.expected_angles.get(name))
            if not cands:
                problems.append("no part of the expected direction in view")
            else:
                try:
                    obs = refine(img, cands[0].prior, offset=frame.offset)
                    blur, width, contrast = obs.quality.blur_px, obs.width_px, obs.quality.contrast_dn / full
                    if blur > s.max_blur_px:
                        problems.append(f"edge blur {blur:.2f} px > {s.max_blur_px}: focus the camera")
                except VisionRejectedError as e:
                    problems.append(f"the part is not measurable: {e}")
            check = CameraCheck(name, mean, sat, contrast, blur, width, tuple(problems))
            self.ui.info(
                f"camera {name}: image {img.shape[1]}x{img.shape[0]} {img.dtype}, level {100 * mean:.0f} %, "
                f"saturated {100 * sat:.3f} %, contrast {100 * contrast:.0f} %, "
                f"focus (edge sigma) {blur:.2f} px, "
                f"part width {width:.1f} px" + ("" if not problems else " -- " + "; ".join(problems))
            )
            checks.append(check)
        return checks

    def grid_targets(self, start: np.ndarray) -> list[np.ndarray]:
        s = self.settings
        ticks = np.linspace(-s.half_span, s.half_span, s.points_per_axis)
        pts = []
        # Serpentine order: consecutive points are neighbours, so tracking predictions are short.
        for i, x in enumerate(ticks):
            ys = ticks if i % 2 == 0 else ticks[::-1]
            for j, y in enumerate(ys):
                zs = ticks if (i * len(ticks) + j) % 2 == 0 else ticks[::-1]
                for z in zs:
                    pts.append(start + np.array([x, y, z]))
        return pts

    def _track(
        self,
        frames: Mapping[str, Frame],
        last: dict[str, CylinderObservation | None],
        predicted: dict[str, np.ndarray | None],
    ) -> dict[str, CylinderObservation | None]:
        s = self.settings
        out: dict[str, CylinderObservation | None] = {}
        for name, frame in frames.items():
            prev = last.get(name)
            obs = None
            try:
                if prev is not None and predicted.get(name) is not None:
                    e = predicted[name]
                    prior = Prior(
                        (float(e[0]), float(e[1])),
                        prev.angle,
                        0.5 * prev.width_px,
                        prev.cap_px,
                        prev.quality.blur_px,
                        4.0,
                    )
                    obs = refine(frame.image, prior, offset=frame.offset)
                else:
                    near = None if prev is None else tuple(prev.end_px)
                    cands = coarse_search(
                        frame.image,
                        offset=frame.offset,
                        expected_angle=s.expected_angles.get(name),
                        near_px=near,
                    )
                    if cands:
                        obs = refine(frame.image, cands[0].prior, offset=frame.offset)
            except VisionRejectedError as e:
                self.ui.info(f"camera {name}: point not measured ({e})")
            out[name] = obs
        return out

    def run_grid(self) -> list[GridSample]:
        s = self.settings
        names = s.linear_axes
        start_axes = self._positions(names)
        origin = np.asarray(s.point_at_zero, dtype=float)
        targets = self.grid_targets(start_axes)
        for t in targets:  # refuse before the first move
            self._check_limits(dict(zip(names, t - s.backlash_approach, strict=True)))
            self._check_limits(dict(zip(names, t, strict=True)))
        samples: list[GridSample] = []
        last: dict[str, CylinderObservation | None] = {}
        try:
            for k, target in enumerate(targets):
                if s.backlash_approach:
                    self._move(dict(zip(names, target - s.backlash_approach, strict=True)))
                self._move(dict(zip(names, target, strict=True)))
                q = self._positions(names) + origin
                predicted = self._predict(samples, q)
                obs = self._track(self._frames(), last, predicted)
                last = {n: (o if o is not None else last.get(n)) for n, o in obs.items()}
                samples.append(GridSample(q, obs))
                seen = sum(o is not None for o in obs.values())
                self.ui.progress(
                    k + 1,
                    len(targets),
                    f"grid point {k + 1}/{len(targets)}: part seen in {seen} of {len(obs)} views",
                )
        except Exception as err:
            self.stop_all()  # an error: stop where we are, no further motion
            raise GridInterruptedError(samples, len(targets), err) from err
        except BaseException:
            self.stop_all()  # Ctrl-C: the same
            raise
        self._move(dict(zip(names, start_axes, strict=True)))
        return samples

    @staticmethod
    def _predict(samples: Sequence[GridSample], q: np.ndarray) -> dict[str, np.ndarray | None]:
        """Image position of the part at q from an affine fit of the samples so far (needs a
        3-D spread), else None (coarse search)."""
        out: dict[str, np.ndarray | None] = {}
        if not samples:
            return out
        for name in samples[0].observations:
            pts = [
                (smp.q, smp.observations[name].end_px)
                for smp in samples
                if smp.observations.get(name) is not None
            ]
            if len(pts) < 6:
                out[name] = None
                continue
            Q = np.array([p[0] for p in pts])
            E = np.array([p[1] for p in pts])
            if np.linalg.matrix_rank(Q - Q.mean(axis=0), tol=1e-9) < 3:
                out[name] = None
                continue
            A = np.column_stack([Q, np.ones(len(Q))])
            sol, *_ = np.linalg.lstsq(A, E, rcond=None)
            out[name] = np.append(q, 1.0) @ sol
        return out

    def fit(self, samples: Sequence[GridSample]) -> dict[str, JacobianFit]:
        s = self.settings
        fits: dict[str, JacobianFit] = {}
        problems = []
        for name in self.cameras:
            pts = [
                (smp.q, smp.observations[name].end_px)
                for smp in samples
                if smp.observations.get(name) is not None
            ]
            frac = len(pts) / max(len(samples), 1)
            if frac < s.min_fraction:
                problems.append(
                    f"camera {name}: the part was tracked at only {len(pts)} of {len(samples)} grid points"
                )
                continue
            try:
                f = fit_jacobian(np.array([p[0] for p in pts]), np.array([p[1] for p in pts]))
            except CalibrationFitError as e:
                problems.append(f"camera {name}: {e}")
                continue
            fits[name] = f
            size = pixel_size_along_axes(f.J) * 1e6
            self.ui.info(
                f"camera {name}: fit residual {f.residual_rms_px:.4f} px rms, "
                f"{f.residual_max_px:.4f} px max over "
                f"{f.points} points ({len(pts) - f.points} rejected); um/px along x, y, z = "
                + ", ".join(f"{v:.4f}" if v < 1e3 else "(along view)" for v in size)
                + f"; roll {math.degrees(camera_roll(f.J)):+.3f} deg"
            )
            if f.residual_rms_px > s.max_residual_px:
                problems.append(
                    f"camera {name}: fit residual {f.residual_rms_px:.3f} px rms > {s.max_residual_px} px"
                )
            if f.residual_max_px > s.max_max_residual_px:
                problems.append(
                    f"camera {name}: worst residual {f.residual_max_px:.3f} px > {s.max_max_residual_px} px"
                )
        if problems:
            raise CalibrationRefusedError("; ".join(problems))
        names = list(fits)
        cams, angle, skew = describe(names, [fits[n].J for n in names])
        skew_txt = ", ".join(
            f"{pair} {math.degrees(a):+.4f} deg" if ok else f"{pair} unobservable"
            for pair, a, ok in zip(("x-y", "x-z", "y-z"), skew.angles, skew.observable, strict=True)
        )
        self.ui.info(
            f"angle between the views of {names[0]} and {names[1]}: {math.degrees(angle):.4f} deg; "
            f"stage skew: {skew_txt}"
        )
        return fits

    def locate_rotation_axes(self, models: Sequence[CameraModel]) -> dict[str, RotationAxisFit]:
        s = self.settings
        out: dict[str, RotationAxisFit] = {}
        for axis, angles in s.rotary.items():
            start = self._positions([axis])[0]
            ends, dirs, got = [], [], []
            exp = [s.rotation_part_angles.get(m.name) for m in models]
            tracker = StereoTracker(s.rotation_part, models, s.diameter, expected_angles=exp)
            try:
                for k, ang in enumerate(angles):
                    self._move({axis: float(ang)})
                    frames = self._frames()
                    tracker.reset()  # a turn moves the part tens of px: acquire afresh each pose
                    try:
                        pose = tracker.update(
                            [frames[m.name].image for m in models], [frames[m.name].offset for m in models]
                        )
                    except VisionRejectedError as e:
                        self.ui.info(f"axis {axis}: pose at {math.degrees(ang):.2f} deg not measured ({e})")
                        tracker.reset()
                        continue
                    ends.append(pose.end)
                    dirs.append(pose.axis)
                    got.append(self._positions([axis])[0])
                    self.ui.progress(k + 1, len(angles), f"axis {axis}: {math.degrees(ang):+.2f} deg")
            except BaseException:
                self.stop_all()
                raise
            self._move({axis: start})
            try:
                fitr = fit_rotation_axis(got, np.array(ends), np.array(dirs))
            except CalibrationFitError as e:
                raise CalibrationRefusedError(f"axis {axis}: {e}") from None
            if fitr.residual_m > s.max_rotation_residual:
                raise CalibrationRefusedError(
                    f"axis {axis}: tracked poses deviate {fitr.residual_m * 1e6:.2f} um rms from a rotation "
                    f"(> {s.max_rotation_residual * 1e6:.2f} um)"
                )
            self.ui.info(
                f"axis {axis}: direction {np.round(fitr.direction, 5).tolist()}, point "
                f"{np.round(fitr.point * 1e6, 2).tolist()} um, residual {fitr.residual_m * 1e6:.3f} um"
            )
            out[axis] = fitr
        return out

    def run(self) -> CalibrationResult:
        """All steps; stops every axis on any error or Ctrl-C."""
        try:
            checks = self.check_cameras()
            bad = [f"camera {c.name}: {'; '.join(c.problems)}" for c in checks if c.problems]
            if bad:
                raise CalibrationRefusedError("; ".join(bad))
            s = self.settings
            n = s.points_per_axis**3
            if not self.ui.confirm(
                f"Move {', '.join(s.linear_axes)} through a {s.points_per_axis}^3 grid of "
                f"+-{s.half_span * 1e6:.0f} um "
                f"({n} positions) around the current position?"
            ):
                raise CalibrationRefusedError("cancelled before moving")
            samples = self.run_grid()
            fits = self.fit(samples)
            models = [
                CameraModel(name, fits[name].J, fits[name].c, *self.cameras[name].sensor_size)
                for name in self.cameras
            ]
            rot = {}
            if s.rotary:
                if not self.ui.confirm(f"Turn {', '.join(s.rotary)} to locate the rotation axes?"):
                    raise CalibrationRefusedError("cancelled before turning the rotary axes")
                rot = self.locate_rotation_axes(models)
        except BaseException:
            self.stop_all()
            raise
        cal = Calibration(
            self.rig_name,
            dt.datetime.now(dt.UTC).replace(microsecond=0),
            {
                m.name: CameraCalibration(
                    m, fits[m.name].residual_rms_px, fits[m.name].residual_max_px, fits[m.name].points
                )
                for m in models
            },
            {
                name: RotationAxisCalibration(name, f.point, f.direction, f.residual_m)
                for name, f in rot.items()
            },
        )
        return CalibrationResult(cal, fits, samples, checks, rot, [])

    def check(
        self,
        calibration: Calibration,
        *,
        max_rms_px: float = 0.3,
        max_position_m: float = 2e-6,
        points_per_axis: int = 3,
    ) -> DriftReport:
        """Validate ``calibration``: a small grid, tracked, against the file's predictions."""
        s = self.settings
        small = WizardSettings(**{**s.__dict__, "points_per_axis": points_per_axis})
        saved, self.settings = self.settings, small
        try:
            samples = self.run_grid()
        except BaseException:
            self.stop_all()
            raise
        finally:
            self.settings = saved
        lines = []
        rms, mx = {}, {}
        for name in self.cameras:
            if name not in calibration.cameras:
                raise CalibrationRefusedError(f"camera {name}: not in the calibration file")
            model = calibration.camera(name)
            r = [
                np.linalg.norm(model.project(smp.q) - smp.observations[name].end_px)
                for smp in samples
                if smp.observations.get(name) is not None
            ]
            if not r:
                raise CalibrationRefusedError(f"camera {name}: the part was not tracked at any check point")
            rms[name] = float(np.sqrt(np.mean(np.square(r))))
            mx[name] = float(np.max(r))
            lines.append(
                f"camera {name}: drift {rms[name]:.3f} px rms, {mx[name]:.3f} px max over {len(r)} points"
            )
        errs = []
        models = [calibration.camera(n) for n in self.cameras]
        for smp in samples:
            if all(smp.observations.get(n) is not None for n in self.cameras):
                X, _ = triangulate(models, [smp.observations[n].end_px for n in self.cameras])
                errs.append(float(np.linalg.norm(X - smp.q)))
        pos_rms = float(np.sqrt(np.mean(np.square(errs)))) if errs else float("inf")
        pos_max = float(np.max(errs)) if errs else float("inf")
        lines.append(
            f"3-D position: {pos_rms * 1e6:.3f} um rms, {pos_max * 1e6:.3f} um max against the stage"
        )
        ok = all(v <= max_rms_px for v in rms.values()) and pos_max <= max_position_m
        lines.append("calibration OK" if ok else "calibration has DRIFTED: recalibrate")
        for line in lines:
            self.ui.info(line)
        return DriftReport(rms, mx, pos_rms, pos_max, ok, tuple(lines))


__all__ = [
    "CalibrationRefusedError",
    "CalibrationResult",
    "CameraCheck",
    "DriftReport",
    "SilentUi",
    "Ui",
    "Wizard",
    "WizardSettings",
]
