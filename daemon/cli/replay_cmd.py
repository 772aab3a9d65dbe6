"""``microrig replay FILE``: re-run vision, geometry and control on a recording and report
where the results differ from what was recorded. Exit 0: identical within tolerance; 1:
differences (listed); 2: unusable input.

Vision and control are rebuilt from the configuration and calibration stored in the recording
(metadata record ``microrig.config``, :mod:`daemon.cli.provenance`), or from
``--config``; recordings older than that record fall back to the config path they name.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from daemon.cli.main import CliError
from daemon.cli.provenance import recorded_config
from daemon.cli.quantities import quantity
from daemon.config import ConfigError
from daemon.config_schema import RigConfig
from daemon.geometry import body_separations
from daemon.recording.reader import RecordingError, iter_records
from daemon.recording.replay import Replayer, Tolerances, replay_file
from daemon.units import ANGLE, LENGTH


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay", help="re-run vision, geometry and control on a recording, report differences"
    )
    p.add_argument("file", type=Path, help="MCAP recording (finished, or cut off by a crash)")
    p.add_argument("--config", help="rig config to rebuild vision and control (default: the recorded copy)")
    p.add_argument("--no-control", action="store_true", help="do not replay control")
    p.add_argument("--no-vision", action="store_true", help="do not re-measure recorded camera frames")
    p.add_argument(
        "--force-tolerance",
        type=float,
        default=1e-12,
        help="control outputs, SI (m/s for positions, rad/s for angles; default: %(default)g)",
    )
    p.add_argument(
        "--distance-tolerance",
        type=quantity(LENGTH, minimum=0.0),
        default=1e-9,
        help="distances, e.g. '1 nm' (bare number: m; default: 1 nm)",
    )
    p.add_argument(
        "--pose-tolerance",
        type=quantity(LENGTH, minimum=0.0),
        default=None,
        help="vision: body end-disk centre, e.g. '1 um' (bare number: m; default: per image encoding,"
        " 1 um for raw/PNG frames, 1.5 um for JPEG)",
    )
    p.add_argument(
        "--axis-tolerance",
        type=quantity(ANGLE, bare_unit="deg", minimum=0.0),
        default=None,
        help="vision: body axis, e.g. '0.01 deg' (bare number: degrees, as before units;"
        " default: per image encoding, 0.01 deg raw/PNG, 0.05 deg JPEG)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def recorded_metadata(path: Path) -> dict[str, dict[str, str]]:
    """Every metadata record before the first message: name -> key/value map."""
    from mcap import records

    out: dict[str, dict[str, str]] = {}
    for record in iter_records(path):
        if isinstance(record, records.Metadata):
            out[record.name] = dict(record.metadata)
        if isinstance(record, records.Message):
            break  # the recorder writes its metadata before any message
    return out


def _control(config: RigConfig):
    from daemon.runtime import assemble

    if not config.is_simulated:
        raise CliError(
            f"{config.source}: replaying control needs the rig kinematics, wired only for the "
            "simulated rig so far; use --no-control",
            exit_code=2,
        )
    from daemon.cli.sim_rig_assembly import SimRig  # its kinematics, as `microrig run` builds it

    rig = SimRig(config, with_cameras=False)
    return assemble.paper_control(config, rig.kinematics)  # as `microrig run` builds it


def _vision(config: RigConfig):
    """The daemon's estimator for ``config`` (as `microrig run` builds it on rendered or real
    cameras: daemon.vision through the calibration; the true models for "ground-truth")."""
    from daemon.runtime.hardware import make_vision

    if isinstance(config.calibration, Path):
        return make_vision(config)
    from daemon.cli.sim_rig_assembly import SimRig
    from daemon.vision.estimator import BodySpec, VisionPoseEstimator

    models = SimRig(config, with_cameras=False).camera_models
    bodies = [
        BodySpec(b.name, b.diameter_m, b.length_m, axis_up=b.arm == "upper") for b in config.bodies.values()
    ]
    return VisionPoseEstimator([models[name] for name in config.cameras], bodies)


def run(args: argparse.Namespace) -> int:
    path: Path = args.file
    if not path.is_file():
        raise CliError(f"{path}: no such file", exit_code=2)
    from drivers.image_channel import ImageMessageError, decode_frame

    given: dict[str, float] = {}
    if args.pose_tolerance is not None:  # one tolerance given holds for every image encoding
        given.update(pose_m=args.pose_tolerance, jpeg_pose_m=args.pose_tolerance)
    if args.axis_tolerance is not None:
        given.update(axis_rad=args.axis_tolerance, jpeg_axis_rad=args.axis_tolerance)
    tolerances = Tolerances(distance_m=args.distance_tolerance, force=args.force_tolerance, **given)
    control = estimator = None
    try:
        metadata = recorded_metadata(path)
        if args.no_control and args.no_vision:
            source_note = None
            report = replay_file(path, Replayer(body_separations, tolerances=tolerances))
        else:
            with recorded_config(path, metadata, args.config) as recorded:
                source_note = recorded.note
                control = None if args.no_control else _control(recorded.config)
                estimator = None if args.no_vision else _vision(recorded.config)
            replayer = Replayer(body_separations, control, estimator, decode_frame, tolerances)
            report = replay_file(path, replayer)
    except (ConfigError, ImageMessageError) as err:
        raise CliError(str(err), exit_code=2) from None
    except RecordingError as err:
        raise CliError(str(err), exit_code=2) from None
    if source_note is not None:
        report.notes.insert(0, source_note)
    if args.json:
        print(json.dumps(report.to_json_dict(), indent=2, default=str))
        return 0 if report.ok else 1
    print(f"{path}: {report.states} states replayed")
    for note in report.notes:
        print(f"  note: {note}")
    if control is None:
        print("  control: not replayed (--no-control)")
    if estimator is None:
        print("  vision: not replayed (--no-vision)")
    for name, s in report.checks.items():
        print(f"  {name}: {s.compared} compared, {s.differing} differ, "
              f"max |diff| {s.max_error:.3g}, rms {s.rms_error:.3g}")
    for d in report.differences:
        print(f"  DIFF {d.line()}")
    print("identical within tolerance" if report.ok else "DIFFERENCES FOUND")
    return 0 if report.ok else 1
