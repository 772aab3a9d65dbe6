"""The value types of the rig configuration (all SI: m, rad, s, Hz), built by
:func:`daemon.config.load_config`. See ``daemon/default_config.toml`` for a commented example.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

# The rig axes of daemon.kinematics: the upper arm moves body b, the lower arm moves body a.
LINEAR_AXES: tuple[str, ...] = ("bx", "by", "bz", "az")
ROTARY_AXES: tuple[str, ...] = ("arx", "ary", "arz")
RIG_AXES: tuple[str, ...] = LINEAR_AXES + ROTARY_AXES
ARMS: dict[str, tuple[str, ...]] = {"upper": ("bx", "by", "bz"), "lower": ("az", "arx", "ary", "arz")}

STAGE_DRIVERS: tuple[str, ...] = ("suruga-ds102", "sigma-shot", "micos-corvus", "cia402")
CAMERA_DRIVERS: tuple[str, ...] = ("sim", "aravis", "replay")
#: Stage drivers the simulated rig has a wire-level emulator for (``port = "sim"``); kept equal to
#: ``sim_backends.emulators.catalog.EMULATORS`` by a test (daemon may not import sim_backends).
SIM_STAGE_DRIVERS: tuple[str, ...] = ("suruga-ds102", "sigma-shot", "micos-corvus")
TRIGGER_MODES: tuple[str, ...] = ("free-run", "software", "line0", "line1", "line2", "line3")

GROUND_TRUTH = "ground-truth"


@dataclass(frozen=True)
class Problem:
    """One thing wrong in a configuration file: ``source`` (the file), ``key`` (dotted path),
    ``line`` (1-based; None when the text is not at hand) and ``message`` (what was expected).
    ``str()``: ``"file:line: key: message"``, as compilers write it."""

    source: str
    key: str
    message: str
    line: int | None = None

    def __str__(self) -> str:
        where = self.source if self.line is None else f"{self.source}:{self.line}"
        return f"{where}: {self.key}: {self.message}" if self.key else f"{where}: {self.message}"


class ConfigError(ValueError):
    """A configuration that cannot be used. The message has one line per :class:`Problem`, each
    naming the file, the line, the key and what was expected; ``problems`` holds them (empty for
    an error of the file as a whole, such as unreadable text)."""

    def __init__(self, message: str, problems: tuple[Problem, ...] = ()) -> None:
        super().__init__(message)
        self.problems = problems

    @classmethod
    def of(cls, problems: list[Problem] | tuple[Problem, ...]) -> ConfigError:
        return cls("\n".join(str(p) for p in problems), tuple(problems))


@dataclass(frozen=True)
class AxisSettings:
    """One rig axis on one controller channel.

    ``step`` is the size of one controller step (m or rad); ``direction`` +1/-1 maps
    controller steps to the rig frame; soft limits and ``max_velocity`` (per s) are enforced
    by the loop and by the driver."""

    name: str
    stage: str
    channel: int
    step: float
    direction: int
    soft_min: float
    soft_max: float
    max_velocity: float
    kind: str

    @property
    def steps_per_unit(self) -> float:
        return 1.0 / self.step


@dataclass(frozen=True)
class StageSettings:
    """A stage controller: ``driver`` of :mod:`drivers.registry`, ``port`` (a device path, a
    pyserial URL, or for CAN the channel), extra driver ``options``, and its rig axes."""

    name: str
    driver: str
    port: str
    options: dict[str, object]
    axes: tuple[str, ...]


@dataclass(frozen=True)
class CameraSettings:
    """A camera: ``driver`` ("sim" | "aravis" | "replay"), ``device`` (serial number, file or
    sim name), ROI ``(x, y, width, height)`` in full-sensor pixels or ``None`` for the full
    sensor, binning, exposure (s), gain (dB), trigger mode, frame rate (Hz)."""

    name: str
    driver: str
    device: str
    roi: tuple[int, int, int, int] | None
    binning: tuple[int, int]
    exposure_s: float
    gain_db: float
    trigger: str
    frame_rate_hz: float


@dataclass(frozen=True)
class BodySettings:
    """A body: held by ``arm`` ("upper" = b, "lower" = a), enveloping cylinder ``diameter_m``
    and ``length_m`` (``math.inf``: runs on out of view, the paper's semi-infinite body)."""

    name: str
    arm: str
    diameter_m: float
    length_m: float = math.inf


@dataclass(frozen=True)
class ControlSettings:
    """Gains of the paper's controller (diagonals): ``K_pp``/``K_pd`` on the 5-D state (3
    positions in 1/s and s^0, 2 angles), ``K_rs``/``K_rd`` of the repulsion, the margin r (m),
    the stuck push gain epsilon_s, and whether the posture (2 axis angles) is controlled."""

    K_pp: tuple[float, ...]
    K_pd: tuple[float, ...]
    K_rs: tuple[float, ...]
    K_rd: tuple[float, ...]
    margin_m: float
    stuck_gain: float
    control_posture: bool


@dataclass(frozen=True)
class LimitSettings:
    """Safety thresholds: hard minimum separation (m), pose jump per cycle (m), staleness of
    frames/poses (s, ``None`` = two periods) and of stage states (s), auto-resume delay (s)."""

    hard_min_separation_m: float
    max_pose_jump_m: float
    stale_after_s: float | None
    stage_stale_after_s: float
    auto_resume_s: float


@dataclass(frozen=True)
class LoopConfig:
    period_s: float
    realtime_priority: int | None


@dataclass(frozen=True)
class TelemetrySettings:
    """zenoh: ``listen`` endpoints, an optional ``security_file`` (zenoh JSON5 with auth and
    access control; required off loopback), image publication rate (Hz, 0 = none) and size."""

    enabled: bool
    listen: tuple[str, ...]
    security_file: Path | None
    image_rate_hz: float
    image_max_side: int


@dataclass(frozen=True)
class RecordingSettings:
    """MCAP recording: default ``path`` (``None``: only with ``--record``), camera image rate
    (Hz, 0 = no images), flush interval (s), the images' encoding (``png`` lossless, ``jpeg``
    lossy and ~30x smaller, ``raw`` foxglove.RawImage) and the JPEG quality (1-100)."""

    path: Path | None
    image_rate_hz: float
    flush_interval_s: float
    image_format: str = "png"  # "png" (lossless), "jpeg" (lossy, ~30x smaller) or "raw"
    jpeg_quality: int = 75


@dataclass(frozen=True)
class FoxgloveSettings:
    """The live Foxglove WebSocket view: ``listen`` is ``HOST:PORT``; a host off loopback is
    refused unless ``allow_remote`` (the server has no authentication: use an SSH tunnel)."""

    enabled: bool = True
    listen: str = "127.0.0.1:8765"
    allow_remote: bool = False


@dataclass(frozen=True)
class SimSettings:
    """The simulated rig: seed, start positions of the rig axes (SI), the measurement noise
    of its ground-truth vision (m, 1 sigma per coordinate) and its cameras: "truth" (frames
    without pixels, ground-truth vision) or "rendered" (rendered frames, daemon.vision)."""

    seed: int
    start_axes: dict[str, float]
    pose_noise_m: float
    cameras: str = "truth"


@dataclass(frozen=True)
class RigConfig:
    """A validated rig configuration. ``source`` is the file it came from."""

    source: str
    rig_name: str
    calibration: Path | str
    loop: LoopConfig
    cameras: dict[str, CameraSettings]
    stages: dict[str, StageSettings]
    axes: dict[str, AxisSettings]
    bodies: dict[str, BodySettings]
    control: ControlSettings
    limits: LimitSettings
    telemetry: TelemetrySettings
    recording: RecordingSettings
    sim: SimSettings | None = None
    foxglove: FoxgloveSettings = FoxgloveSettings()

    @property
    def is_simulated(self) -> bool:
        return self.sim is not None
