"""``microrig replay FILE``: re-run geometry and control (and vision, once an estimator from
camera frames exists) on a recording and report where the results differ from what was
recorded. Exit 0: identical within tolerance; 1: differences (listed); 2: unusable input.

The controller is rebuilt from the rig configuration the recording names (metadata
``microrig.config``) or from ``--config``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from daemon.cli.main import CliError
from daemon.config import ConfigError, load_config
from daemon.geometry import body_separations
from daemon.recording.reader import RecordingError, iter_records
from daemon.recording.replay import Replayer, Tolerances, replay_file


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="re-run geometry and control on a recording; report differences")
    p.add_argument("file", type=Path, help="MCAP recording (finished, or cut off by a crash)")
    p.add_argument("--config", help="rig configuration to rebuild the controller (default: the recorded one)")
    p.add_argument("--no-control", action="store_true", help="check geometry only")
    p.add_argument("--force-tolerance", type=float, default=1e-12, help="m/s or rad/s (default: %(default)g)")
    p.add_argument("--distance-tolerance", type=float, default=1e-9, help="m (default: %(default)g)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def recorded_metadata(path: Path) -> dict[str, str]:
    from mcap import records

    for record in iter_records(path):
        if isinstance(record, records.Metadata) and record.name == "microrig":
            return dict(record.metadata)
        if isinstance(record, records.Message):
            break  # the recorder writes its metadata before any message
    return {}


def _control(config_path: str | None):
    from daemon.runtime import assemble
    from daemon.runtime.control_adapter import PaperControl

    try:
        config = load_config(config_path)
    except ConfigError as err:
        raise CliError(str(err), exit_code=2) from None
    if not config.is_simulated:
        raise CliError(
            f"{config.source}: replaying control needs the rig kinematics, wired only for the "
            "simulated rig so far; use --no-control",
            exit_code=2,
        )
    from sim_backends.sim_rig import SimRig  # its kinematics, as `microrig run` builds it

    rig = SimRig(config)
    return PaperControl(
        rig.kinematics,
        assemble.gains(config),  # the same gains as `microrig run`
        controlled=assemble.loop_settings(config).controlled_body,
        control_posture=config.control.control_posture and {"arx", "ary"} <= set(config.axes),
    )


def run(args: argparse.Namespace) -> int:
    path: Path = args.file
    if not path.is_file():
        raise CliError(f"{path}: no such file", exit_code=2)
    try:
        metadata = recorded_metadata(path)
        control = None
        if not args.no_control:
            control = _control(args.config or metadata.get("config"))
        replayer = Replayer(
            body_separations,
            control,
            tolerances=Tolerances(distance_m=args.distance_tolerance, force=args.force_tolerance),
        )
        report = replay_file(path, replayer)
    except RecordingError as err:
        raise CliError(str(err), exit_code=2) from None
    if args.json:
        print(json.dumps(report.to_json_dict(), indent=2, default=str))
        return 0 if report.ok else 1
    print(f"{path}: {report.states} states replayed")
    for note in report.notes:
        print(f"  note: {note}")
    if control is None:
        print("  control: not replayed (--no-control)")
    print("  vision: not replayed (no camera-frame pose estimator in daemon.vision yet)")
    for name, s in report.checks.items():
        print(f"  {name}: {s.compared} compared, {s.differing} differ, max |diff| {s.max_error:.3g}")
    for d in report.differences:
        print(f"  DIFF {d.line()}")
    print("identical within tolerance" if report.ok else "DIFFERENCES FOUND")
    return 0 if report.ok else 1
