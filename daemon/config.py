"""Loading and validating the rig configuration (one TOML file).

:func:`load_config` reads a file (``None``: the embedded default, ``daemon/default_config.toml``,
the simulated rig ``sim``) and returns a :class:`daemon.config_schema.RigConfig` in SI units,
or raises :class:`ConfigError` naming the file, the key and what was expected. Unknown keys are
refused (a typo must not silently fall back to a default). Quantities go through
:mod:`daemon.units` (``"985 um"``, ``"20 ms"``, ``"1.5 deg"``); a rate is a quantity over a
time (``"2 mm/s"``, ``"10 deg/s"``).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

from daemon import units
from daemon.config_schema import (
    ARMS,
    CAMERA_DRIVERS,
    GROUND_TRUTH,
    RIG_AXES,
    ROTARY_AXES,
    TRIGGER_MODES,
    AxisSettings,
    BodySettings,
    CameraSettings,
    ConfigError,
    ControlSettings,
    LimitSettings,
    LoopConfig,
    RecordingSettings,
    RigConfig,
    SimSettings,
    StageSettings,
    TelemetrySettings,
)

__all__ = ["ConfigError", "RigConfig", "load_config", "parse_config", "default_config_path"]

_MISSING: Any = object()
SIM_PORT = "sim"
#: ``[sim] cameras``: frames without pixels + ground-truth vision, or rendered + daemon.vision.
SIM_CAMERAS = ("truth", "rendered")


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
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from None
    return parse_config(data, source, base_dir or Path.cwd())


class _Table:
    """One TOML table being read: every accessor names ``source: where.key`` in its errors,
    and :meth:`done` refuses keys nobody asked for."""

    def __init__(self, data: object, where: str, source: str) -> None:
        self.source = source
        self.where = where
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: {where or 'top level'}: expected a table, got {_short(data)}")
        self.data: dict[str, Any] = data
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.where}.{name}" if self.where else name

    def error(self, name: str, message: str) -> ConfigError:
        return ConfigError(f"{self.source}: {self.key(name)}: {message}")

    def get(self, name: str, default: Any = _MISSING) -> Any:
        self.used.add(name)
        if name in self.data:
            return self.data[name]
        if default is _MISSING:
            raise self.error(name, "missing (required)")
        return default

    def has(self, name: str) -> bool:
        return name in self.data

    def table(self, name: str, required: bool = True) -> _Table:
        value = self.get(name, _MISSING if required else {})
        return _Table(value, self.key(name), self.source)

    def tables(self, name: str, required: bool = True) -> dict[str, _Table]:
        outer = self.table(name, required)
        out = {}
        for sub in outer.data:
            if not _is_name(sub):
                raise outer.error(sub, "names must be letters, digits, '_' or '-', starting with a letter")
            out[sub] = outer.table(sub)
        return out

    def quantity(self, name: str, kind: str, default: Any = _MISSING) -> float:
        if name not in self.data and default is not _MISSING:
            self.used.add(name)
            return default
        value = self.get(name)
        return self._units(lambda: units.parse_quantity(value, kind, self.key(name)))

    def vector(self, name: str, kind: str, n: int, default: Any = _MISSING) -> tuple[float, ...]:
        if name not in self.data and default is not _MISSING:
            self.used.add(name)
            return default
        value = self.get(name)
        return self._units(lambda: units.parse_vector(value, kind, n, self.key(name)))

    def rate(self, name: str, kind: str, default: Any = _MISSING) -> float:
        """A quantity per second: ``"2 mm/s"`` or a bare number (SI per second)."""
        if name not in self.data and default is not _MISSING:
            self.used.add(name)
            return default
        value = self.get(name)
        if isinstance(value, str) and "/" in value:
            top, _, bottom = value.partition("/")
            bottom = bottom.strip()
            if not bottom or bottom[0].isalpha():
                bottom = f"1 {bottom}"
            number = self._units(lambda: units.parse_quantity(top.strip(), kind, self.key(name)))
            per = self._units(lambda: units.parse_quantity(bottom, units.TIME, self.key(name)))
            if per <= 0:
                raise self.error(name, f"the time in {value!r} must be > 0")
            return number / per
        return self._units(lambda: units.parse_quantity(value, kind, self.key(name)))

    def _units(self, parse: Callable[[], Any]) -> Any:
        try:
            return parse()
        except units.UnitError as err:
            raise ConfigError(f"{self.source}: {err}") from None

    def string(self, name: str, default: Any = _MISSING, choices: tuple[str, ...] | None = None) -> str:
        value = self.get(name, default)
        if not isinstance(value, str) or not value:
            raise self.error(name, f"expected a non-empty string, got {_short(value)}")
        if choices is not None and value not in choices:
            raise self.error(name, f"expected one of {', '.join(choices)}, got {value!r}")
        return value

    def integer(self, name: str, lo: int, hi: int, default: Any = _MISSING) -> int:
        value = self.get(name, default)
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise self.error(name, f"expected an integer in [{lo}, {hi}], got {_short(value)}")
        return value

    def number(
        self, name: str, lo: float = -math.inf, hi: float = math.inf, default: Any = _MISSING
    ) -> float:
        value = self.get(name, default)
        if isinstance(value, bool) or not isinstance(value, int | float) or not lo <= value <= hi:
            raise self.error(name, f"expected a number in [{lo}, {hi}], got {_short(value)}")
        return float(value)

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        value = self.get(name, default)
        if not isinstance(value, bool):
            raise self.error(name, f"expected true or false, got {_short(value)}")
        return value

    def gains(self, name: str, n: int, default: float) -> tuple[float, ...]:
        """A diagonal gain: one number (every element) or a list of ``n`` numbers, each >= 0."""
        value = self.get(name, default)
        items = value if isinstance(value, list) else [value]
        if len(items) not in (1, n):
            raise self.error(name, f"expected one number or a list of {n}, got {len(items)} values")
        out = []
        for item in items:
            if isinstance(item, bool) or not isinstance(item, int | float) or not 0 <= item < math.inf:
                raise self.error(name, f"expected finite numbers >= 0, got {_short(item)}")
            out.append(float(item))
        return tuple(out * n if len(out) == 1 else out)

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            expected = ", ".join(sorted(self.used)) or "nothing"
            where = f"[{self.where}]" if self.where else "top level"
            raise ConfigError(f"{self.source}: {where}: unknown key {unknown[0]!r} (expected: {expected})")


def parse_config(data: dict[str, Any], source: str = "<config>", base_dir: Path | None = None) -> RigConfig:
    """Validate an already parsed TOML document. Relative paths are taken from ``base_dir``."""
    base = base_dir or Path.cwd()
    top = _Table(data, "", source)

    rig = top.table("rig")
    rig_name = rig.string("name")
    if not _is_name(rig_name):
        raise rig.error("name", f"expected letters, digits, '_' or '-' (a zenoh key chunk), got {rig_name!r}")
    calibration_text = rig.string("calibration")
    rig.done()

    loop_t = top.table("loop", required=False)
    period = loop_t.quantity("period", units.TIME, 0.02)
    if not 1e-3 <= period <= 1.0:
        raise loop_t.error("period", f"expected 1 ms to 1 s, got {period} s")
    priority = loop_t.integer("realtime_priority", 0, 99, 40)
    loop_t.done()
    loop = LoopConfig(period, priority or None)

    sim = _sim(top, source)
    cameras = {name: _camera(name, t, sim is not None) for name, t in top.tables("cameras").items()}
    if len(cameras) < 2:
        raise ConfigError(
            f"{source}: cameras: at least two cameras are needed for 3-D poses, got {len(cameras)}"
        )
    simulated_cams = [c.name for c in cameras.values() if c.driver == "sim"]
    if simulated_cams and sim is None:
        raise ConfigError(f"{source}: cameras.{simulated_cams[0]}.driver: 'sim' cameras need a [sim] table")
    if sim is not None and len(simulated_cams) != len(cameras):
        real = next(c.name for c in cameras.values() if c.driver != "sim")
        raise ConfigError(f"{source}: cameras.{real}.driver: a [sim] rig uses only 'sim' cameras")

    stages: dict[str, StageSettings] = {}
    axes: dict[str, AxisSettings] = {}
    for name, t in top.tables("stages").items():
        stage, stage_axes = _stage(name, t, sim is not None)
        for axis in stage_axes:
            if axis.name in axes:
                raise t.error(f"axes.{axis.name}", f"axis already bound to stage {axes[axis.name].stage!r}")
            axes[axis.name] = axis
        stages[name] = stage
    for needed in ARMS["upper"]:
        if needed not in axes:
            raise ConfigError(
                f"{source}: stages: no stage binds rig axis {needed!r} (the upper arm needs bx, by, bz)"
            )
    if sim is not None:
        for axis_name in sim.start_axes:
            if axis_name not in axes:
                raise ConfigError(f"{source}: sim.start.{axis_name}: no stage binds this axis")
            a = axes[axis_name]
            if not a.soft_min <= sim.start_axes[axis_name] <= a.soft_max:
                raise ConfigError(f"{source}: sim.start.{axis_name}: outside its soft limits")

    bodies = {name: _body(name, t) for name, t in top.tables("bodies").items()}
    upper = [b.name for b in bodies.values() if b.arm == "upper"]
    lower = [b.name for b in bodies.values() if b.arm == "lower"]
    if len(upper) != 1 or not lower:
        raise ConfigError(
            f"{source}: bodies: expected exactly one body on the upper arm and at least one on "
            f"the lower arm, got upper={upper}, lower={lower}"
        )

    control = _control(top.table("control"))
    limits = _limits(top.table("limits", required=False), period)
    if limits.hard_min_separation_m >= control.margin_m:
        raise ConfigError(f"{source}: limits.hard_min_separation: must be smaller than control.margin")
    telemetry = _telemetry(top.table("telemetry", required=False), base)
    recording = _recording(top.table("recording", required=False), base)
    top.done()

    if calibration_text == GROUND_TRUTH:
        if sim is None:
            raise ConfigError(f"{source}: rig.calibration: {GROUND_TRUTH!r} is only for the simulated rig")
        calibration: Path | str = GROUND_TRUTH
    else:
        calibration = _path(base, calibration_text)
        if not calibration.is_file():
            raise ConfigError(f"{source}: rig.calibration: no such file {calibration}")
        _check_calibration(source, calibration, cameras)

    return RigConfig(
        source=source,
        rig_name=rig_name,
        calibration=calibration,
        loop=loop,
        cameras=cameras,
        stages=stages,
        axes=axes,
        bodies=bodies,
        control=control,
        limits=limits,
        telemetry=telemetry,
        recording=recording,
        sim=sim,
    )


def _camera(name: str, t: _Table, simulated: bool) -> CameraSettings:
    driver = t.string("driver", choices=CAMERA_DRIVERS)
    device = t.string("device", default=name)
    roi = None
    if t.has("roi"):
        values = t.get("roi")
        if (
            not isinstance(values, list)
            or len(values) != 4
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in values)
            or values[0] < 0
            or values[1] < 0
            or values[2] < 1
            or values[3] < 1
        ):
            raise t.error(
                "roi",
                f"expected [x, y, width, height] in pixels (x, y >= 0; sizes >= 1), got {_short(values)}",
            )
        roi = (values[0], values[1], values[2], values[3])
    binning_values = t.get("binning", [1, 1])
    if (
        not isinstance(binning_values, list)
        or len(binning_values) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 8 for v in binning_values)
    ):
        raise t.error(
            "binning", f"expected [horizontal, vertical] integers 1-8, got {_short(binning_values)}"
        )
    exposure = t.quantity("exposure", units.TIME, 2e-3)
    if not 0 < exposure <= 1.0:
        raise t.error("exposure", f"expected > 0 and <= 1 s, got {exposure} s")
    gain = t.number("gain_db", 0.0, 48.0, 0.0)
    trigger = t.string("trigger", "free-run", TRIGGER_MODES)
    rate = t.quantity("frame_rate", units.FREQUENCY, 50.0)
    if not 0 < rate <= 1000:
        raise t.error("frame_rate", f"expected > 0 and <= 1 kHz, got {rate} Hz")
    t.done()
    return CameraSettings(
        name, driver, device, roi, (binning_values[0], binning_values[1]), exposure, gain, trigger, rate
    )


def _stage(name: str, t: _Table, simulated: bool) -> tuple[StageSettings, list[AxisSettings]]:
    from drivers.registry import driver_names  # the registry is the one list of drivers

    driver = t.string("driver", choices=driver_names())
    port = t.string("port")
    if port == SIM_PORT and not simulated:
        raise t.error("port", f"{SIM_PORT!r} (an emulator) needs a [sim] table")
    options: dict[str, object] = {}
    if t.has("baudrate"):
        options["baudrate"] = t.integer("baudrate", 300, 4_000_000)
    extra = t.table("options", required=False)
    for key, value in extra.data.items():
        extra.used.add(key)
        if isinstance(value, dict | list) or not isinstance(value, str | int | float | bool):
            raise extra.error(key, f"expected a string, number or boolean, got {_short(value)}")
        options[key] = value
    axis_tables = t.tables("axes")
    if not axis_tables:
        raise t.error("axes", "expected at least one axis")
    axes = []
    channels: dict[int, str] = {}
    for axis_name, at in axis_tables.items():
        if axis_name not in RIG_AXES:
            raise t.error(f"axes.{axis_name}", f"unknown rig axis; expected one of {', '.join(RIG_AXES)}")
        axis = _axis(axis_name, name, at)
        if axis.channel in channels:
            raise at.error("channel", f"channel {axis.channel} already used by axis {channels[axis.channel]}")
        channels[axis.channel] = axis_name
        axes.append(axis)
    t.done()
    return StageSettings(name, driver, port, options, tuple(a.name for a in axes)), axes


def _axis(name: str, stage: str, t: _Table) -> AxisSettings:
    rotary = name in ROTARY_AXES
    kind = units.ANGLE if rotary else units.LENGTH
    channel = t.integer("channel", 1, 255)
    step = t.quantity("step", kind)
    if not step > 0:
        raise t.error("step", f"expected > 0, got {step}")
    direction = t.integer("direction", -1, 1, 1)
    if direction == 0:
        raise t.error("direction", "expected 1 or -1, got 0")
    soft_min = t.quantity("soft_min", kind)
    soft_max = t.quantity("soft_max", kind)
    if not soft_min < soft_max:
        raise t.error("soft_max", f"must be greater than soft_min ({soft_min} < {soft_max} expected)")
    max_velocity = t.rate("max_velocity", kind)
    if not max_velocity > 0:
        raise t.error("max_velocity", f"expected > 0, got {max_velocity}")
    t.done()
    return AxisSettings(
        name,
        stage,
        channel,
        step,
        direction,
        soft_min,
        soft_max,
        max_velocity,
        "rotary" if rotary else "linear",
    )


def _body(name: str, t: _Table) -> BodySettings:
    arm = t.string("arm", choices=tuple(ARMS))
    diameter = t.quantity("diameter", units.LENGTH)
    if not diameter > 0:
        raise t.error("diameter", f"expected > 0, got {diameter}")
    length = t.quantity("length", units.LENGTH, math.inf)
    if not length > 0:
        raise t.error(
            "length", f"expected > 0 (or leave it out for a body running on out of view), got {length}"
        )
    t.done()
    return BodySettings(name, arm, diameter, length)


def _control(t: _Table) -> ControlSettings:
    K_pp = t.gains("K_pp", 5, 0.3)
    K_pd = t.gains("K_pd", 5, 0.002)
    K_rs = t.gains("K_rs", 3, 0.3)
    K_rd = t.gains("K_rd", 3, 0.02)
    margin = t.quantity("margin", units.LENGTH)
    if not margin > 0:
        raise t.error("margin", f"expected > 0, got {margin}")
    stuck = t.number("stuck_gain", 0.0, 100.0, 0.5)
    posture = t.boolean("control_posture", False)
    t.done()
    return ControlSettings(K_pp, K_pd, K_rs, K_rd, margin, stuck, posture)


def _limits(t: _Table, period: float) -> LimitSettings:
    hard_min = t.quantity("hard_min_separation", units.LENGTH, 50e-6)
    jump = t.quantity("max_pose_jump", units.LENGTH, 300e-6)
    stale = t.quantity("stale_after", units.TIME, None)
    stage_stale = t.quantity("stage_stale_after", units.TIME, 0.5)
    auto = t.quantity("auto_resume_after", units.TIME, 0.5)
    for key, value in (
        ("hard_min_separation", hard_min),
        ("max_pose_jump", jump),
        ("stage_stale_after", stage_stale),
    ):
        if not value > 0:
            raise t.error(key, f"expected > 0, got {value}")
    if stale is not None and not stale >= period:
        raise t.error("stale_after", f"expected at least one period ({period} s), got {stale} s")
    if not auto >= 0:
        raise t.error("auto_resume_after", f"expected >= 0, got {auto}")
    t.done()
    return LimitSettings(hard_min, jump, stale, stage_stale, auto)


def _telemetry(t: _Table, base: Path) -> TelemetrySettings:
    from daemon.telemetry.session import TelemetryConfigError, parse_endpoint

    enabled = t.boolean("enabled", True)
    listen_values = t.get("listen", ["tcp/127.0.0.1:7447"])
    if isinstance(listen_values, str):
        listen_values = [listen_values]
    if not isinstance(listen_values, list) or not listen_values:
        raise t.error("listen", f"expected a list of zenoh endpoints, got {_short(listen_values)}")
    security = None
    if t.has("security_file"):
        security = _path(base, t.string("security_file"))
        if not security.is_file():
            raise t.error("security_file", f"no such file {security}")
    for value in listen_values:
        try:
            endpoint = parse_endpoint(value)
        except TelemetryConfigError as err:
            raise t.error("listen", str(err)) from None
        if not endpoint.is_loopback and security is None:
            raise t.error(
                "listen",
                f"{value!r} is off loopback: a security_file (authentication + access control) is required",
            )
    rate = t.quantity("image_rate", units.FREQUENCY, 2.0)
    if not 0 <= rate <= 50:
        raise t.error("image_rate", f"expected 0-50 Hz, got {rate}")
    side = t.integer("image_max_side", 16, 8192, 320)
    t.done()
    return TelemetrySettings(enabled, tuple(listen_values), security, rate, side)


def _recording(t: _Table, base: Path) -> RecordingSettings:
    path = _path(base, t.string("path")) if t.has("path") else None
    rate = t.quantity("image_rate", units.FREQUENCY, 5.0)
    if not 0 <= rate <= 100:
        raise t.error("image_rate", f"expected 0-100 Hz, got {rate}")
    flush = t.quantity("flush_interval", units.TIME, 1.0)
    if not 0 < flush <= 10:
        raise t.error("flush_interval", f"expected > 0 and <= 10 s (a crash loses at most this), got {flush}")
    t.done()
    return RecordingSettings(path, rate, flush)


def _sim(top: _Table, source: str) -> SimSettings | None:
    if not top.has("sim"):
        top.used.add("sim")
        return None
    t = top.table("sim")
    seed = t.integer("seed", 0, 2**63 - 1, 0)
    noise = t.quantity("pose_noise", units.LENGTH, 0.0)
    if not noise >= 0:
        raise t.error("pose_noise", f"expected >= 0, got {noise}")
    cameras = t.string("cameras", "truth", choices=SIM_CAMERAS)
    start_t = t.table("start", required=False)
    start = {}
    for axis_name in list(start_t.data):
        if axis_name not in RIG_AXES:
            raise start_t.error(axis_name, f"unknown rig axis; expected one of {', '.join(RIG_AXES)}")
        kind = units.ANGLE if axis_name in ROTARY_AXES else units.LENGTH
        start[axis_name] = start_t.quantity(axis_name, kind)
    start_t.done()
    t.done()
    return SimSettings(seed, start, noise, cameras)


def _check_calibration(source: str, path: Path, cameras: dict[str, CameraSettings]) -> None:
    """The calibration must load and hold a camera model for every configured camera."""
    from daemon.vision.calibration_file import CalibrationFileError, load_calibration

    try:
        calibration = load_calibration(path)
    except CalibrationFileError as err:
        raise ConfigError(f"{source}: rig.calibration: {err}") from None
    missing = [name for name in cameras if name not in calibration.cameras]
    if missing:
        have = ", ".join(calibration.cameras) or "none"
        raise ConfigError(
            f"{source}: rig.calibration: {path} has no camera {missing[0]!r} (it has {have}); "
            "calibrate every configured camera"
        )


def _path(base: Path, text: str) -> Path:
    p = Path(text).expanduser()
    return p if p.is_absolute() else base / p


def _is_name(text: object) -> bool:
    return (
        isinstance(text, str)
        and 0 < len(text) <= 64
        and text[0].isascii()
        and text[0].isalpha()
        and all(ch.isascii() and (ch.isalnum() or ch in "_-") for ch in text)
    )


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
