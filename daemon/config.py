"""Loading and validating the rig configuration (one TOML file).

:func:`load_config` reads a file (``None``: the embedded default, ``daemon/default_config.toml``,
the simulated rig ``sim``) and returns a :class:`daemon.config_schema.RigConfig` in SI units,
or raises one :class:`ConfigError` listing every problem of the file, each as
``file:line: key: what was expected``.

- Every dimensioned value is a quoted number with its unit, parsed by :mod:`daemon.units`
  (pint): ``"985 um"``, ``"20 ms"``, ``"1.5 deg"``, ``"2 mm/s"``; its dimension is checked
  (``"1 mm"`` is not a speed) and a number without a unit is refused, showing the unit
  expected. Bare numbers are SI only where :mod:`daemon.config_keys` says so (the gains).
- Every length, speed, gain and period has a plausible range (:mod:`daemon.config_keys`,
  printed by ``microrig config keys``); outside it is an error naming the range.
- Unknown keys are refused with the closest known key ("did you mean 'margin'?"): a typo
  must not silently fall back to a default.
- ``[stages.X.options]`` are checked against the driver's declared options and their types
  (:func:`drivers.registry.driver_options`), and each stage controller is built (no I/O) so
  that the driver's own checks of channels and option values run here, not at ``run``.
- Camera ROIs are checked against the binning and the calibrated sensor size.
"""

from __future__ import annotations

import math
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from daemon import config_keys as keys
from daemon.config_reader import Report, Table, is_name, short
from daemon.config_schema import (
    ARMS,
    CAMERA_DRIVERS,
    GROUND_TRUTH,
    RIG_AXES,
    ROTARY_AXES,
    SIM_STAGE_DRIVERS,
    TRIGGER_MODES,
    AxisSettings,
    BodySettings,
    CameraSettings,
    ConfigError,
    ControlSettings,
    FoxgloveSettings,
    LimitSettings,
    LoopConfig,
    Problem,
    RecordingSettings,
    RigConfig,
    SimSettings,
    StageSettings,
    TelemetrySettings,
)
from daemon.toml_lines import key_lines

__all__ = [
    "ConfigError",
    "RigConfig",
    "load_config",
    "parse_config",
    "parse_config_text",
    "default_config_path",
]

SIM_PORT = "sim"
#: ``[sim] cameras``: frames without pixels + ground-truth vision, or rendered + daemon.vision.
SIM_CAMERAS = ("truth", "rendered")
IMAGE_FORMATS = ("png", "jpeg", "raw")  # recorded camera images (drivers.compressed_image)
#: Trigger modes a simulated camera has (it has no trigger lines).
SIM_TRIGGERS = ("free-run", "software")


def default_config_path() -> Path:
    """The embedded default configuration (package data)."""
    return Path(str(resources.files("daemon") / "default_config.toml"))


def load_config(path: str | Path | None = None) -> RigConfig:
    """Read and validate ``path`` (``None``: the embedded default)."""
    file = default_config_path() if path is None else Path(path)
    try:
        text = file.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{file}: no such file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{file}: cannot read: {err}") from None
    return parse_config_text(text, str(file), file.parent)


def parse_config_text(text: str, source: str = "<config>", base_dir: Path | None = None) -> RigConfig:
    """Validate TOML ``text``; errors carry the line of each key."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        found = re.search(r"\(at line (\d+), column \d+\)", str(err))
        line = int(found.group(1)) if found else None
        problem = Problem(source, "", f"not valid TOML: {err}", line)
        raise ConfigError(str(problem), (problem,)) from None
    return parse_config(data, source, base_dir or Path.cwd(), key_lines(text))


def parse_config(
    data: dict[str, Any],
    source: str = "<config>",
    base_dir: Path | None = None,
    lines: dict[tuple[str, ...], int] | None = None,
) -> RigConfig:
    """Validate an already parsed TOML document. Relative paths are taken from ``base_dir``;
    ``lines`` (from :func:`daemon.toml_lines.key_lines`) puts line numbers in the errors."""
    base = base_dir or Path.cwd()
    report = Report(source, lines)
    top = Table(report, data)
    if top.dead:
        report.add((), f"expected a TOML document (a table), got {short(data)}")
        report.raise_if_any()

    rig_t = top.table("rig")
    rig_name = rig_t.string("name")
    if rig_name is not None and not is_name(rig_name):
        rig_t.error("name", f"expected letters, digits, '_' or '-' (a zenoh key chunk), got {rig_name!r}")
        rig_name = None
    calibration_text = rig_t.string("calibration")
    rig_t.done()

    loop_t = top.table("loop", required=False)
    period = loop_t.quantity("period", keys.PERIOD)
    priority = loop_t.integer("realtime_priority", keys.REALTIME_PRIORITY)
    loop_t.done()

    sim, start_t = _sim(top)
    simulated = top.has("sim")
    cameras = _cameras(top, sim, simulated)
    stages, axes, bound = _stages(top, simulated)
    if sim is not None and start_t is not None:
        _check_start(start_t, sim, axes, bound)
    bodies = _bodies(top)
    control = _control(top.table("control"))
    limits_t = top.table("limits", required=False)
    limits = _limits(limits_t, period)
    if control is not None and limits is not None and not limits.hard_min_separation_m < control.margin_m:
        if limits_t.has("hard_min_separation"):
            top.report.add(
                ("limits", "hard_min_separation"),
                "must be smaller than control.margin (the repulsion starts first)",
            )
        else:
            top.report.add(
                ("control", "margin"),
                f"must be larger than limits.hard_min_separation ({limits.hard_min_separation_m * 1e6:g} um)",
            )
    telemetry = _telemetry(top.table("telemetry", required=False), base)
    recording = _recording(top.table("recording", required=False), base)
    foxglove = _foxglove(top.table("foxglove", required=False))
    top.done()

    calibration = _calibration(rig_t, calibration_text, base, simulated, cameras)
    report.raise_if_any()
    assert rig_name is not None and period is not None and priority is not None
    assert sim is not None or not simulated
    assert control is not None and limits is not None and telemetry is not None and recording is not None
    assert foxglove is not None
    assert calibration is not None
    return RigConfig(
        source=source,
        rig_name=rig_name,
        calibration=calibration,
        loop=LoopConfig(period, priority or None),
        cameras=cameras,
        stages=stages,
        axes=axes,
        bodies=bodies,
        control=control,
        limits=limits,
        telemetry=telemetry,
        recording=recording,
        sim=sim,
        foxglove=foxglove,
    )


# ---------------------------------------------------------------------------------- cameras
def _cameras(top: Table, sim: SimSettings | None, simulated: bool) -> dict[str, CameraSettings]:
    tables = top.tables("cameras")
    cameras = {}
    for name, t in tables.items():
        camera = _camera(name, t, sim)
        if camera is not None:
            cameras[name] = camera
    if top.has("cameras") and len(tables) < 2:
        top.error("cameras", f"at least two cameras are needed for 3-D poses, got {len(tables)}")
    for camera in cameras.values():
        if camera.driver == "sim" and not simulated:
            tables[camera.name].error("driver", "'sim' cameras need a [sim] table")
        elif camera.driver != "sim" and simulated:
            tables[camera.name].error("driver", "a [sim] rig uses only 'sim' cameras")
    return cameras


def _camera(name: str, t: Table, sim: SimSettings | None) -> CameraSettings | None:
    mark = t.report.mark()
    driver = t.string("driver", choices=CAMERA_DRIVERS)
    device = t.string("device", default=name)
    roi = _roi(t)
    binning = _binning(t)
    exposure = t.quantity("exposure", keys.EXPOSURE)
    gain = t.number("gain_db", keys.GAIN_DB)
    trigger = t.string("trigger", "free-run", TRIGGER_MODES)
    rate = t.quantity("frame_rate", keys.FRAME_RATE)
    if roi is not None and binning is not None and (roi[2] % binning[0] or roi[3] % binning[1]):
        t.error(
            "roi",
            f"width x height {roi[2]}x{roi[3]} must be multiples of binning {binning[0]}x{binning[1]}",
        )
    if driver == "sim" and trigger is not None and trigger not in SIM_TRIGGERS:
        t.error("trigger", f"a simulated camera has no trigger lines: use {' or '.join(SIM_TRIGGERS)}")
    if sim is not None and sim.cameras == "rendered" and binning is not None and binning[0] != binning[1]:
        t.error("binning", f"the rendered simulated cameras bin squarely (e.g. [2, 2]), got {list(binning)}")
    t.done()
    if t.report.since(mark):
        return None
    assert driver and device and exposure is not None and gain is not None and trigger and rate is not None
    assert binning is not None
    return CameraSettings(name, driver, device, roi, binning, exposure, gain, trigger, rate)


def _roi(t: Table) -> tuple[int, int, int, int] | None:
    values = t.get("roi", None)
    if values is None:
        return None
    if (
        not isinstance(values, list)
        or len(values) != 4
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in values)
        or values[0] < 0
        or values[1] < 0
        or values[2] < 1
        or values[3] < 1
    ):
        t.error(
            "roi", f"expected [x, y, width, height] in pixels (x, y >= 0; sizes >= 1), got {short(values)}"
        )
        return None
    return (values[0], values[1], values[2], values[3])


def _binning(t: Table) -> tuple[int, int] | None:
    values = t.get("binning", [1, 1])
    if (
        not isinstance(values, list)
        or len(values) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 8 for v in values)
    ):
        t.error("binning", f"expected [horizontal, vertical] integers 1-8, got {short(values)}")
        return None
    return (values[0], values[1])


# ----------------------------------------------------------------------------------- stages
def _stages(
    top: Table, simulated: bool
) -> tuple[dict[str, StageSettings], dict[str, AxisSettings], dict[str, dict[str, Any]]]:
    """The stage controllers, the valid axes, and every axis table named in the file (rig axis ->
    its raw table, for the checks of [sim.start])."""
    stages: dict[str, StageSettings] = {}
    axes: dict[str, AxisSettings] = {}
    bound: dict[str, dict[str, Any]] = {}
    for name, t in top.tables("stages").items():
        stage, stage_axes = _stage(name, t, simulated)
        for axis in stage_axes:
            if axis.name in axes:
                t.error(f"axes.{axis.name}", f"axis already bound to stage {axes[axis.name].stage!r}")
            else:
                axes[axis.name] = axis
        axis_tables = t.data.get("axes")
        if isinstance(axis_tables, dict):
            bound.update({k: v for k, v in axis_tables.items() if isinstance(v, dict)})
        if stage is not None:
            stages[name] = stage
    if top.has("stages"):
        for needed in ARMS["upper"]:
            if needed not in bound:
                top.error("stages", f"no stage binds rig axis {needed!r} (the upper arm needs bx, by, bz)")
    return stages, axes, bound


def _stage(name: str, t: Table, simulated: bool) -> tuple[StageSettings | None, list[AxisSettings]]:
    from drivers.registry import driver_names, driver_options  # the registry is the one list of drivers

    mark = t.report.mark()
    driver = t.string("driver", choices=driver_names())
    port = t.string("port")
    if port == SIM_PORT and not simulated:
        t.error("port", f"{SIM_PORT!r} (an emulator) needs a [sim] table")
    elif port == SIM_PORT and driver is not None and driver not in SIM_STAGE_DRIVERS:
        t.error("port", f"the simulated rig has no {driver} emulator (it has {', '.join(SIM_STAGE_DRIVERS)})")
    declared = None
    if driver is not None:
        try:
            declared = driver_options(driver)
        except ImportError as err:  # an optional dependency of this driver is not installed
            t.error("driver", f"the {driver} driver cannot be loaded: {err}")
    options: dict[str, object] = {}
    if t.has("baudrate"):
        baudrate = t.integer("baudrate", keys.BAUDRATE)
        if declared is not None and "baudrate" not in declared:
            t.error("baudrate", f"the {driver} driver takes no baudrate")
        elif baudrate is not None:
            options["baudrate"] = baudrate
    extra = t.table("options", required=False)
    for key, value in extra.data.items():
        extra.used.add(key)
        if declared is None:
            continue
        if key not in declared:
            extra.key_error(key, _unknown_option(key, driver or "", declared))
        elif key in options:
            extra.key_error(key, f"{key} is given twice (also as stages.{name}.{key})")
        elif (problem := declared[key].problem(value)) is not None:
            extra.key_error(key, problem)
        else:
            options[key] = value
    extra.done()

    axes = []
    channels: dict[int, str] = {}
    axis_tables = t.tables("axes")
    if isinstance(t.data.get("axes"), dict) and not t.data["axes"]:
        t.error("axes", "expected at least one axis")
    for axis_name, at in axis_tables.items():
        if axis_name not in RIG_AXES:
            guess = _close(axis_name, RIG_AXES)
            t.error(f"axes.{axis_name}", f"unknown rig axis{guess}; expected one of {', '.join(RIG_AXES)}")
            continue
        axis = _axis(axis_name, name, at)
        if axis is None:
            continue
        if axis.channel in channels:
            at.error("channel", f"channel {axis.channel} already used by axis {channels[axis.channel]}")
            continue
        channels[axis.channel] = axis_name
        axes.append(axis)
    t.done()
    if t.report.since(mark):
        return None, axes
    assert driver is not None and port is not None
    stage = StageSettings(name, driver, port, options, tuple(a.name for a in axes))
    _check_driver(t, stage, axes)
    return stage, axes


def _unknown_option(key: str, driver: str, declared: dict[str, Any]) -> str:
    guess = _close(key, tuple(declared))
    takes = ", ".join(option.summary() for option in declared.values())
    return f"not an option of the {driver} driver{guess}; it takes {takes}"


def _check_driver(t: Table, stage: StageSettings, axes: list[AxisSettings]) -> None:
    """Build the controller (a constructor does no I/O): its own checks of channels and option
    values then fail here, in ``config check``, rather than at ``run``."""
    from drivers.registry import create_stage_controller
    from drivers.stage import AxisConfig

    # The same mapping as daemon.runtime.assemble.axis_configs, from the settings being built.
    configs = {
        a.name: AxisConfig(
            name=a.name,
            channel=a.channel,
            steps_per_unit=a.steps_per_unit,
            direction=a.direction,
            soft_min=a.soft_min,
            soft_max=a.soft_max,
            max_velocity=a.max_velocity,
            kind="rotary" if a.kind == "rotary" else "linear",
        )
        for a in axes
    }
    try:
        create_stage_controller(stage.driver, stage.port, configs, **stage.options)
    except (ValueError, TypeError, KeyError) as err:
        t.error(_blame(str(err), t, stage), f"the {stage.driver} driver refuses this: {err}")


def _blame(message: str, t: Table, stage: StageSettings) -> str:
    """The key a driver's complaint is about, for its line: an option it names, or the channel
    of an axis it names; else the stage itself ("")."""
    for option in stage.options:
        if re.search(rf"\b{re.escape(option)}\b", message):
            return option if option in t.data else f"options.{option}"
    for axis in stage.axes:
        if "channel" in message and re.search(rf"\baxis '?{re.escape(axis)}\b", message):
            return f"axes.{axis}.channel"
    return ""


def _axis(name: str, stage: str, t: Table) -> AxisSettings | None:
    mark = t.report.mark()
    rotary = name in ROTARY_AXES
    channel = t.integer("channel", keys.CHANNEL)
    step = t.quantity("step", keys.ROTARY_STEP if rotary else keys.LINEAR_STEP)
    direction = t.integer("direction", keys.DIRECTION)
    if direction == 0:
        t.error("direction", "expected 1 or -1, got 0")
    limit = keys.ROTARY_SOFT_LIMIT if rotary else keys.LINEAR_SOFT_LIMIT
    soft_min = t.quantity("soft_min", limit)
    soft_max = t.quantity("soft_max", limit)
    if soft_min is not None and soft_max is not None and not soft_min < soft_max:
        t.error(
            "soft_max", f"must be greater than soft_min ({t.data['soft_max']!r} <= {t.data['soft_min']!r})"
        )
    max_velocity = t.quantity(
        "max_velocity", keys.ROTARY_MAX_VELOCITY if rotary else keys.LINEAR_MAX_VELOCITY
    )
    t.done()
    if t.report.since(mark):
        return None
    assert channel is not None and step is not None and direction is not None
    assert soft_min is not None and soft_max is not None and max_velocity is not None
    kind = "rotary" if rotary else "linear"
    return AxisSettings(name, stage, channel, step, direction, soft_min, soft_max, max_velocity, kind)


# ----------------------------------------------------------------------------------- bodies
def _bodies(top: Table) -> dict[str, BodySettings]:
    tables = top.tables("bodies")
    bodies = {}
    for name, t in tables.items():
        arm = t.string("arm", choices=tuple(ARMS))
        diameter = t.quantity("diameter", keys.DIAMETER)
        length = t.quantity("length", keys.LENGTH)
        t.done()
        if arm is not None and diameter is not None and (length is not None or not t.has("length")):
            bodies[name] = BodySettings(name, arm, diameter, math.inf if length is None else length)
    arms = [t.data.get("arm") for t in tables.values()]
    if top.has("bodies") and len(bodies) == len(tables) and (arms.count("upper") != 1 or "lower" not in arms):
        upper = [n for n, b in bodies.items() if b.arm == "upper"]
        lower = [n for n, b in bodies.items() if b.arm == "lower"]
        top.error(
            "bodies",
            "expected exactly one body on the upper arm and at least one on the lower arm, "
            f"got upper={upper}, lower={lower}",
        )
    return bodies


# ---------------------------------------------------------------------------- control, limits
def _control(t: Table) -> ControlSettings | None:
    mark = t.report.mark()
    K_pp = t.gains("K_pp", 5, keys.K_PP)
    K_pd = t.gains("K_pd", 5, keys.K_PD)
    K_rs = t.gains("K_rs", 3, keys.K_RS)
    K_rd = t.gains("K_rd", 3, keys.K_RD)
    margin = t.quantity("margin", keys.MARGIN)
    stuck = t.number("stuck_gain", keys.STUCK_GAIN)
    posture = t.boolean("control_posture", False)
    t.done()
    if t.report.since(mark) or t.dead:
        return None
    assert (
        K_pp and K_pd and K_rs and K_rd and margin is not None and stuck is not None and posture is not None
    )
    return ControlSettings(K_pp, K_pd, K_rs, K_rd, margin, stuck, posture)


def _limits(t: Table, period: float | None) -> LimitSettings | None:
    mark = t.report.mark()
    hard_min = t.quantity("hard_min_separation", keys.HARD_MIN_SEPARATION)
    jump = t.quantity("max_pose_jump", keys.MAX_POSE_JUMP)
    stale = t.quantity("stale_after", keys.STALE_AFTER)
    stage_stale = t.quantity("stage_stale_after", keys.STAGE_STALE_AFTER)
    auto = t.quantity("auto_resume_after", keys.AUTO_RESUME_AFTER)
    if stale is not None and period is not None and not stale >= period:
        t.error(
            "stale_after",
            f"expected at least one loop period ({period * 1e3:g} ms), got {t.data['stale_after']!r}",
        )
    t.done()
    if t.report.since(mark) or t.dead:
        return None
    assert hard_min is not None and jump is not None and stage_stale is not None and auto is not None
    return LimitSettings(hard_min, jump, stale, stage_stale, auto)


# ------------------------------------------------------------------------ telemetry, recording
def _telemetry(t: Table, base: Path) -> TelemetrySettings | None:
    from daemon.telemetry.session import TelemetryConfigError, parse_endpoint

    mark = t.report.mark()
    enabled = t.boolean("enabled", True)
    listen_values = t.get("listen", ["tcp/127.0.0.1:7447"])
    if isinstance(listen_values, str):
        listen_values = [listen_values]
    if not isinstance(listen_values, list) or not listen_values:
        t.error("listen", f"expected a list of zenoh endpoints, got {short(listen_values)}")
        listen_values = []
    security = None
    if t.has("security_file"):
        text = t.string("security_file")
        if text is not None:
            security = _path(base, text)
            if not security.is_file():
                t.error("security_file", f"no such file {security}")
    for value in listen_values:
        try:
            endpoint = parse_endpoint(value)
        except TelemetryConfigError as err:
            t.error("listen", str(err))
            continue
        if not endpoint.is_loopback and security is None and not t.has("security_file"):
            t.error(
                "listen",
                f"{value!r} is off loopback: a security_file (authentication + access control) is required",
            )
    rate = t.quantity("image_rate", keys.TELEMETRY_IMAGE_RATE)
    side = t.integer("image_max_side", keys.IMAGE_MAX_SIDE)
    t.done()
    if t.report.since(mark) or t.dead:
        return None
    assert enabled is not None and rate is not None and side is not None
    return TelemetrySettings(enabled, tuple(listen_values), security, rate, side)


def _recording(t: Table, base: Path) -> RecordingSettings | None:
    mark = t.report.mark()
    text = t.string("path") if t.has("path") else None
    rate = t.quantity("image_rate", keys.RECORDING_IMAGE_RATE)
    flush = t.quantity("flush_interval", keys.FLUSH_INTERVAL)
    image_format = t.string("image_format", "png", choices=IMAGE_FORMATS)
    quality = t.integer("jpeg_quality", keys.JPEG_QUALITY)
    t.done()
    if t.report.since(mark) or t.dead:
        return None
    assert rate is not None and flush is not None and image_format is not None and quality is not None
    return RecordingSettings(None if text is None else _path(base, text), rate, flush, image_format, quality)


def _foxglove(t: Table) -> FoxgloveSettings | None:
    from daemon.telemetry.foxglove_live import FoxgloveConfigError, is_loopback, parse_listen

    mark = t.report.mark()
    enabled = t.boolean("enabled", True)
    listen = t.string("listen", FoxgloveSettings.listen)
    allow_remote = t.boolean("allow_remote", False)
    if listen is not None:
        try:
            host, _port = parse_listen(listen, "listen")
        except FoxgloveConfigError as err:
            t.error("listen", str(err).removeprefix("listen: "))
        else:
            if not is_loopback(host) and allow_remote is False:
                t.error(
                    "listen",
                    f"{listen!r} is off loopback and the live view has no authentication: set"
                    " allow_remote = true to serve it there, or reach it through an SSH tunnel",
                )
    t.done()
    if t.report.since(mark) or t.dead:
        return None
    assert enabled is not None and listen is not None and allow_remote is not None
    return FoxgloveSettings(enabled, listen, allow_remote)


# -------------------------------------------------------------------------------------- sim
def _sim(top: Table) -> tuple[SimSettings | None, Table | None]:
    """[sim] (None: absent or wrong) and its [sim.start] table."""
    if not top.has("sim"):
        top.used.add("sim")
        return None, None
    t = top.table("sim")
    mark = t.report.mark()
    seed = t.integer("seed", keys.SEED)
    noise = t.quantity("pose_noise", keys.POSE_NOISE)
    cameras = t.string("cameras", "truth", choices=SIM_CAMERAS)
    start_t = t.table("start", required=False)
    start = {}
    for axis_name in list(start_t.data):
        if axis_name not in RIG_AXES:
            start_t.used.add(axis_name)
            start_t.key_error(
                axis_name,
                f"unknown rig axis{_close(axis_name, RIG_AXES)}; expected one of {', '.join(RIG_AXES)}",
            )
            continue
        limit = keys.ROTARY_SOFT_LIMIT if axis_name in ROTARY_AXES else keys.LINEAR_SOFT_LIMIT
        value = start_t.quantity(axis_name, limit)
        if value is not None:
            start[axis_name] = value
    start_t.done()
    t.done()
    if t.report.since(mark) or t.dead:
        return None, start_t
    assert seed is not None and noise is not None and cameras is not None
    return SimSettings(seed, start, noise, cameras), start_t


def _check_start(
    start_t: Table, sim: SimSettings, axes: dict[str, AxisSettings], bound: dict[str, dict[str, Any]]
) -> None:
    for axis_name, value in sim.start_axes.items():
        if axis_name not in bound:
            start_t.error(axis_name, "no stage binds this axis")
        elif axis_name in axes:
            a = axes[axis_name]
            if not a.soft_min <= value <= a.soft_max:
                raw = bound[axis_name]
                start_t.error(
                    axis_name, f"outside its soft limits ({raw.get('soft_min')!r} to {raw.get('soft_max')!r})"
                )


# ------------------------------------------------------------------------------ calibration
def _calibration(
    rig_t: Table, text: str | None, base: Path, simulated: bool, cameras: dict[str, CameraSettings]
) -> Path | str | None:
    if text is None:
        return None
    if text == GROUND_TRUTH:
        if not simulated:
            rig_t.error("calibration", f"{GROUND_TRUTH!r} is only for the simulated rig")
            return None
        return GROUND_TRUTH
    path = _path(base, text)
    if not path.is_file():
        rig_t.error("calibration", f"no such file {path}")
        return None
    return path if _check_calibration(rig_t, path, cameras) else None


def _check_calibration(rig_t: Table, path: Path, cameras: dict[str, CameraSettings]) -> bool:
    """The calibration must load and hold a camera model for every configured camera, and each
    camera's ROI must fit the sensor that calibration measured."""
    from daemon.vision.calibration_file import CalibrationFileError, load_calibration

    try:
        calibration = load_calibration(path)
    except CalibrationFileError as err:
        rig_t.error("calibration", str(err))
        return False
    ok = True
    for name, camera in cameras.items():
        if name not in calibration.cameras:
            have = ", ".join(calibration.cameras) or "none"
            rig_t.error(
                "calibration",
                f"{path} has no camera {name!r} (it has {have}); calibrate every configured camera",
            )
            ok = False
            continue
        model = calibration.camera(name)
        if camera.roi is not None:
            x, y, w, h = camera.roi
            if x + w > model.width or y + h > model.height:
                rig_t.report.add(
                    ("cameras", name, "roi"),
                    f"ROI {w}x{h}+{x}+{y} leaves the {model.width}x{model.height} sensor of {path.name} "
                    f"(x + width <= {model.width}, y + height <= {model.height})",
                )
                ok = False
    return ok


# ---------------------------------------------------------------------------------- helpers
def _path(base: Path, text: str) -> Path:
    p = Path(text).expanduser()
    return p if p.is_absolute() else base / p


def _close(name: str, choices: tuple[str, ...]) -> str:
    import difflib

    guess = difflib.get_close_matches(name, choices, n=1, cutoff=0.6)
    return f" (did you mean {guess[0]!r}?)" if guess else ""
