"""``microrig calibrate [--config PATH] [--output PATH] [--yes] [--check CALIB]``.

With no ``--config`` (or a config with ``[sim]``) it calibrates the simulated rig: stage
emulators behind the real drivers and rendering cameras whose true calibration is the simulated
rig's own (``sim_backends/sim_truth.toml``, what ``microrig run`` renders), or a random
perturbation of it with ``--seed N``. With a hardware config it opens the configured stages and cameras.

Interactive by default: it asks before moving and before saving (``--yes``: no questions).
``--check CALIB`` moves through a small grid and reports the drift of an existing calibration
(exit 0 OK, 4 drifted). A refused calibration exits 3 and names the camera/axis and why.
Ctrl-C or any error stops every axis first.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any, TextIO

from daemon.cli.main import CliError
from daemon.units import LENGTH, UnitError, parse_quantity


class ConsoleUi:
    """Progress on stdout (stderr with ``--json``, which keeps stdout for the JSON), questions
    answered on stdin (``assume_yes``: never asks)."""

    def __init__(self, assume_yes: bool, stream: TextIO | None = None) -> None:
        self.assume_yes = assume_yes
        self.stream = stream

    def _print(self, text: str, end: str = "\n") -> None:
        print(text, end=end, flush=True, file=self.stream or sys.stdout)

    def info(self, message: str) -> None:
        self._print(message)

    def progress(self, done: int, total: int, message: str) -> None:
        if done == total or done % max(1, total // 10) == 0:
            self._print(f"[{done:>4}/{total}] {message}")

    def confirm(self, question: str) -> bool:
        if self.assume_yes:
            self._print(f"{question} [y/N] y (--yes)")
            return True
        self._print(f"{question} [y/N] ", end="")
        line = sys.stdin.readline()
        if not line:
            self._print("(no answer: no)")
            return False
        return line.strip().lower() in ("y", "yes")


def _stand_in_calibration(data: dict, path: Path) -> Path:
    """A nominal calibration naming every configured camera (only so the config parses)."""
    import datetime as dt

    from daemon.vision.calibration_file import Calibration, CameraCalibration, save_calibration
    from daemon.vision.camera_model import default_rig_cameras

    names = list((data.get("cameras") or {}).keys()) or ["i", "j"]
    nominal = default_rig_cameras()
    cams = {}
    for k, name in enumerate(names):
        m = nominal[k % 2]
        cams[name] = CameraCalibration(m.__class__(name, m.J, m.c, m.width, m.height), 0.0, 0.0, 0)
    if len(cams) < 2:
        cams["_stand_in"] = CameraCalibration(nominal[1], 0.0, 0.0, 0)
    return save_calibration(Calibration("stand-in", dt.datetime.now(dt.UTC), cams), path)


def _load_config_for_calibration(path: str):  # noqa: ANN202 - a RigConfig
    """Load a config whose rig.calibration file may not exist yet (it is what we are about to
    write): the loader requires an existing file, so a missing one is stood in for by an empty
    temporary file while parsing."""
    import tempfile
    import tomllib

    from daemon.config import parse_config
    from daemon.config_schema import ConfigError

    file = Path(path)
    try:
        data = tomllib.loads(file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{file}: no such file") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"{file}: cannot read: {err}") from None
    rig = data.get("rig")
    target = rig.get("calibration") if isinstance(rig, dict) else None
    if isinstance(target, str) and target != "ground-truth":
        wanted = (file.parent / target) if not Path(target).is_absolute() else Path(target)
        if not wanted.is_file():
            with tempfile.TemporaryDirectory() as tmp:
                rig["calibration"] = str(_stand_in_calibration(data, Path(tmp) / "stand-in.toml"))
                config = parse_config(data, str(file), file.parent)
            from dataclasses import replace

            return replace(config, calibration=wanted)
    return parse_config(data, str(file), file.parent)


def _open_rig(args: argparse.Namespace):  # noqa: ANN202 - returns (context, controllers, cameras, settings)
    from calibration.wizard import WizardSettings
    from daemon.config import load_config
    from daemon.config_schema import ConfigError

    try:
        config = _load_config_for_calibration(args.config) if args.config else load_config(None)
    except ConfigError as e:
        raise CliError(str(e), 2) from None
    if args.output is None:
        # Where the daemon will read it: the config's rig.calibration (a path), else
        # ./calibration.toml (always for the embedded default: never write into the package).
        named = args.config and isinstance(config.calibration, Path)
        args.output = str(config.calibration) if named else "calibration.toml"
    span = args.span
    upper = next(b for b in config.bodies.values() if b.arm == "upper")
    # b hangs from above: from its free end the body runs up the image (v is downward).
    angles = {name: -math.pi / 2 for name in config.cameras}
    if config.sim is not None:
        from daemon.cli.calibration_sim_rig import CalibrationSimRig

        rig = CalibrationSimRig(config, seed=args.seed)
        rig.start()
        settings = WizardSettings(
            point_at_zero=tuple(rig.point_at_zero),
            half_span=span,
            points_per_axis=args.grid,
            diameter=upper.diameter_m,
            expected_angles=angles,
        )
        return rig, rig.controllers, rig.cameras, settings, config.rig_name
    from daemon.runtime.assemble import RigStartError, close_stages, open_stages
    from drivers.camera import CameraSettings, Roi, TriggerMode, create_camera
    from drivers.errors import DeviceError

    try:
        controllers = open_stages(config)
    except RigStartError as e:
        raise CliError(f"stages did not start: {e}", 1) from None
    cameras = {}
    try:
        for name, c in config.cameras.items():
            cs = CameraSettings(
                roi=Roi(*c.roi) if c.roi else None,
                binning=c.binning,
                exposure=c.exposure_s,
                gain=c.gain_db,
                trigger=TriggerMode.parse(c.trigger),
                frame_rate=c.frame_rate_hz,
            )
            cam = create_camera(c.driver, name, c.device, cs)
            cam.configure()
            cam.activate()
            cameras[name] = cam
    except (DeviceError, KeyError, ValueError) as e:
        for cam in cameras.values():
            cam.close()
        close_stages(controllers)
        raise CliError(f"cameras did not start: {e}", 1) from None
    except BaseException:
        for cam in cameras.values():
            cam.close()
        close_stages(controllers)
        raise

    class _Hardware:
        def close(self) -> None:
            for cam in cameras.values():
                cam.close()
            close_stages(controllers)

    settings = WizardSettings(
        half_span=span, points_per_axis=args.grid, diameter=upper.diameter_m, expected_angles=angles
    )
    return _Hardware(), controllers, cameras, settings, config.rig_name


def check_writable(path: Path) -> None:
    """Refuse, before anything moves, an output the calibration could not be saved to."""
    parent = path.resolve().parent
    if not parent.is_dir():
        raise CliError(f"--output {path}: no such directory {parent}", 2)
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise CliError(f"--output {path}: not writable by this user", 2)


def save_partial(path: Path, err: Any) -> Path:
    """The grid points measured before an interruption, as JSON beside the output (SI units,
    rig frame; each camera's observation or null where the part was not found)."""
    partial = path.with_name(path.name + ".partial.json")
    points = [
        {
            "q_m": [float(v) for v in sample.q],
            "observations": {
                name: None
                if obs is None
                else {"end_px": [float(v) for v in obs.end_px], "angle_rad": float(obs.angle),
                      "width_px": float(obs.width_px)}
                for name, obs in sample.observations.items()
            },
        }
        for sample in err.samples
    ]
    body = {"planned_points": err.planned, "measured_points": len(points), "stopped_by": str(err.cause),
            "points": points}
    partial.write_text(json.dumps(body, indent=1) + "\n")
    return partial


def _run(args: argparse.Namespace) -> int:
    from calibration.wizard import CalibrationRefusedError, GridInterruptedError, Wizard
    from daemon.vision.calibration_file import CalibrationFileError, load_calibration, save_calibration

    try:
        args.span = parse_quantity(args.span, LENGTH, "--span")
    except UnitError as e:
        raise CliError(str(e), 2) from None
    if not 1e-6 <= args.span <= 1e-3:
        raise CliError(f"--span: expected 1 um to 1 mm, got {args.span * 1e6:g} um", 2)
    if args.grid < 2:
        raise CliError("--grid: expected at least 2 points per axis", 2)
    existing = None
    if args.check:
        try:
            existing = load_calibration(args.check)
        except CalibrationFileError as e:
            raise CliError(str(e), 2) from None
    ui = ConsoleUi(args.yes, sys.stderr if args.json else None)
    if args.check is None and args.output is not None:
        check_writable(Path(args.output))  # before the rig opens, let alone moves
    rig, controllers, cameras, settings, rig_name = _open_rig(args)
    if args.check is None:
        check_writable(Path(args.output))  # the default the config gave
    try:
        wizard = Wizard(controllers, cameras, settings, ui, rig_name=rig_name)
        if existing is not None:
            if not ui.confirm(
                f"Move {', '.join(settings.linear_axes)} through a check grid of "
                f"+-{settings.half_span * 1e6:.0f} um?"
            ):
                raise CliError("cancelled", 1)
            report = wizard.check(existing, points_per_axis=min(args.grid, 3))
            if args.json:
                print(json.dumps({
                    "ok": report.ok,
                    "per_camera_rms_px": report.per_camera_rms_px,
                    "per_camera_max_px": report.per_camera_max_px,
                    "position_rms_m": report.position_rms_m,
                    "position_max_m": report.position_max_m,
                    "lines": list(report.lines),
                }))
            return 0 if report.ok else 4
        out = Path(args.output)
        try:
            result = wizard.run()
        except CalibrationRefusedError as e:
            raise CliError(f"calibration refused: {e}", 3) from None
        except GridInterruptedError as e:
            partial = save_partial(out, e)
            kept = f"the {len(e.samples)} points measured are in {partial}"
            raise CliError(f"{e}; every axis stopped; {kept}", 1) from None
        if not ui.confirm(f"Save the calibration to {out}?"):
            print(json.dumps({"ok": False, "saved": None}) if args.json else "not saved")
            return 1
        save_calibration(result.calibration, out)
        if args.json:
            print(json.dumps({"ok": True, "saved": str(out), "summary": list(result.summary)}))
        else:
            print(f"saved {out}")
        return 0
    finally:
        rig.close()


def register(sub: argparse._SubParsersAction) -> None:  # noqa: SLF001
    p = sub.add_parser("calibrate", help="calibrate the cameras against the stages (wizard)")
    p.add_argument("--config", help="rig config TOML (default: the simulated rig)")
    p.add_argument(
        "--output", help="where to save (default: the config's rig.calibration, else ./calibration.toml)"
    )
    p.add_argument("--yes", action="store_true", help="no questions: move and save")
    p.add_argument("--json", action="store_true", help="print the outcome as JSON on stdout")
    p.add_argument("--check", metavar="CALIB", help="validate an existing calibration, report drift")
    p.add_argument("--grid", type=int, default=5, help="grid points per axis (default: %(default)s)")
    p.add_argument("--span", default="100 um", help="grid half-span per axis (default: %(default)s)")
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="simulated rig: a random true calibration from this seed (default: the simulated "
        "rig's own true cameras, sim_backends/sim_truth.toml, as `microrig run` renders them)",
    )
    p.set_defaults(func=_run)
