"""Every checked key of the rig configuration: its unit, its plausible range for a micro-assembly
rig, its default and what it means. :mod:`daemon.config` checks values against these, and
``microrig config keys`` prints them (:func:`reference`), so the documentation is the check.

The ranges are for this kind of rig (parts of ~1 mm under two microscopes, stages with travels of
millimetres and steps of nanometres to micrometres, a loop of tens of hertz). They are wide
enough for any sensible setting and narrow enough to catch a slipped unit: ``"20 s"`` for
``"20 ms"``, ``"1 m"`` for ``"1 mm"``, a gain of ``1e308``. Dimensioned keys take a quoted
number with its unit; a bare number is SI only where a key says so (the gains).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

from daemon import units


@dataclass(frozen=True)
class Quantity:
    """A dimensioned key: a quoted number with a unit of ``kind``, within ``lo`` .. ``hi``
    (inclusive, written with units). ``default``: the value when the key is left out; None:
    the key is required, unless ``optional`` (then left out means None, as ``doc`` explains)."""

    kind: units.Kind
    lo: str
    hi: str
    default: str | None
    doc: str
    optional: bool = False

    @property
    def required(self) -> bool:
        return self.default is None and not self.optional

    @functools.cached_property
    def bounds(self) -> tuple[float, float]:
        """``(lo, hi)`` in SI."""
        return (self._si(self.lo), self._si(self.hi))

    @functools.cached_property
    def default_si(self) -> float | None:
        return None if self.default is None else self._si(self.default)

    def range_text(self) -> str:
        return f"{self.lo} to {self.hi}"

    def unit_text(self) -> str:
        return f"{self.kind} ({self.kind.units})"

    def _si(self, text: str) -> float:
        return units.parse_quantity(text, self.kind, "config_keys", unit_required=True)


@dataclass(frozen=True)
class Number:
    """A key written as a bare number in the documented ``unit`` (``"1"``: dimensionless), within
    ``lo`` .. ``hi``. With ``kind``, a quoted value with a unit of that kind is taken too."""

    unit: str
    lo: float
    hi: float
    default: float | None
    doc: str
    kind: units.Kind | None = None

    @property
    def bounds(self) -> tuple[float, float]:
        return (self.lo, self.hi)

    def range_text(self) -> str:
        unit = "" if self.unit == "1" else f" {self.unit}"
        return f"{self.lo:g} to {self.hi:g}{unit}"

    def unit_text(self) -> str:
        words = "number (dimensionless)" if self.unit == "1" else f"number in {self.unit}"
        return words + (f", or '<n> {self.kind.example}'" if self.kind else "")


@dataclass(frozen=True)
class Integer:
    """An integer key within ``lo`` .. ``hi``; ``default`` None: required, unless ``optional``."""

    lo: int
    hi: int
    default: int | None
    doc: str
    optional: bool = False

    def range_text(self) -> str:
        return f"{self.lo} to {self.hi}"

    def unit_text(self) -> str:
        return "integer"


Spec = Quantity | Number | Integer

# --- [loop] ---------------------------------------------------------------------------------
PERIOD = Quantity(
    units.TIME, "1 ms", "500 ms", "20 ms", "the loop period (one cycle: frames, vision, control)"
)
REALTIME_PRIORITY = Integer(0, 99, 40, "SCHED_FIFO priority of the loop thread (0: don't ask)")

# --- [limits] -------------------------------------------------------------------------------
HARD_MIN_SEPARATION = Quantity(
    units.LENGTH, "1 um", "1 mm", "50 um", "below this separation the rig holds (latched); < control.margin"
)
MAX_POSE_JUMP = Quantity(
    units.LENGTH,
    "1 um",
    "1 mm",
    "300 um",
    "a pose moving more than this in one cycle is a rejected measurement",
)
STALE_AFTER = Quantity(
    units.TIME,
    "1 ms",
    "500 ms",
    None,
    "frames/poses older than this hold the rig (left out: 3 periods; >= 1 period)",
    optional=True,
)
STAGE_STALE_AFTER = Quantity(
    units.TIME, "10 ms", "2 s", "500 ms", "stage states older than this hold the rig"
)
AUTO_RESUME_AFTER = Quantity(
    units.TIME, "0 s", "60 s", "500 ms", "a measurement hold ends after this long healthy"
)

# --- [control] ------------------------------------------------------------------------------
K_PP = Number(
    "1/s", 0.0, 10.0, 0.3, "attraction gain on the state error (one number or 5: x y z, 2 angles)", units.RATE
)
K_PD = Number("1", 0.0, 1.0, 0.002, "attraction gain on the state error's rate (one number or 5)")
K_RS = Number("1/s", 0.0, 10.0, 0.3, "repulsion spring (one number or 3)", units.RATE)
K_RD = Number("1", 0.0, 1.0, 0.02, "repulsion damper (one number or 3)")
MARGIN = Quantity(
    units.LENGTH, "1 um", "5 mm", None, "r, the depth of the repulsion region round every obstacle"
)
STUCK_GAIN = Number("1", 0.0, 5.0, 0.5, "epsilon_s: the stuck push's speed as a fraction of the attraction's")

# --- [telemetry], [recording] ---------------------------------------------------------------
TELEMETRY_IMAGE_RATE = Quantity(
    units.FREQUENCY, "0 Hz", "50 Hz", "2 Hz", "camera images published over zenoh (0: none)"
)
IMAGE_MAX_SIDE = Integer(16, 8192, 320, "published images are scaled to at most this many pixels a side")
RECORDING_IMAGE_RATE = Quantity(units.FREQUENCY, "0 Hz", "100 Hz", "5 Hz", "camera images recorded (0: none)")
JPEG_QUALITY = Integer(1, 100, 75, "JPEG quality of recorded images (image_format = \"jpeg\")")
FLUSH_INTERVAL = Quantity(
    units.TIME, "10 ms", "10 s", "1 s", "recording flush interval: a crash loses at most this"
)

# --- [cameras.<name>] -----------------------------------------------------------------------
EXPOSURE = Quantity(units.TIME, "1 us", "1 s", "2 ms", "exposure time")
GAIN_DB = Number("dB", 0.0, 48.0, 0.0, "analogue gain")
FRAME_RATE = Quantity(units.FREQUENCY, "1 Hz", "1 kHz", "50 Hz", "frame rate (free-run trigger)")

# --- [stages.<name>] and its axes -----------------------------------------------------------
BAUDRATE = Integer(300, 4_000_000, None, "serial bit rate (left out: the driver's default)", optional=True)
CHANNEL = Integer(1, 255, None, "the controller's axis number (the driver may allow fewer)")
DIRECTION = Integer(-1, 1, 1, "+1 or -1: the sign from controller steps to the rig frame")
LINEAR_STEP = Quantity(units.LENGTH, "0.1 nm", "100 um", None, "one controller step of a linear axis")
ROTARY_STEP = Quantity(units.ANGLE, "0.00001 deg", "1 deg", None, "one controller step of a rotary axis")
LINEAR_SOFT_LIMIT = Quantity(units.LENGTH, "-100 mm", "100 mm", None, "soft_min / soft_max of a linear axis")
ROTARY_SOFT_LIMIT = Quantity(units.ANGLE, "-360 deg", "360 deg", None, "soft_min / soft_max of a rotary axis")
LINEAR_MAX_VELOCITY = Quantity(units.SPEED, "1 um/s", "20 mm/s", None, "speed limit of a linear axis")
ROTARY_MAX_VELOCITY = Quantity(
    units.ANGULAR_SPEED, "0.01 deg/s", "90 deg/s", None, "speed limit of a rotary axis"
)

# --- [bodies.<name>] ------------------------------------------------------------------------
DIAMETER = Quantity(units.LENGTH, "1 um", "10 mm", None, "diameter of the body's enveloping cylinder")
LENGTH = Quantity(
    units.LENGTH, "1 um", "100 mm", None, "its length (left out: runs on out of view)", optional=True
)

# --- [sim] ----------------------------------------------------------------------------------
SEED = Integer(0, 2**63 - 1, 0, "seed of the simulated rig's noise")
POSE_NOISE = Quantity(units.LENGTH, "0 um", "50 um", "0 um", "'truth' cameras: 1 sigma per coordinate")

_LINEAR = "bx|by|bz|az"
_ROTARY = "arx|ary|arz"

REFERENCE: tuple[tuple[str, Spec], ...] = (
    ("loop.period", PERIOD),
    ("loop.realtime_priority", REALTIME_PRIORITY),
    ("limits.hard_min_separation", HARD_MIN_SEPARATION),
    ("limits.max_pose_jump", MAX_POSE_JUMP),
    ("limits.stale_after", STALE_AFTER),
    ("limits.stage_stale_after", STAGE_STALE_AFTER),
    ("limits.auto_resume_after", AUTO_RESUME_AFTER),
    ("control.K_pp", K_PP),
    ("control.K_pd", K_PD),
    ("control.K_rs", K_RS),
    ("control.K_rd", K_RD),
    ("control.margin", MARGIN),
    ("control.stuck_gain", STUCK_GAIN),
    ("telemetry.image_rate", TELEMETRY_IMAGE_RATE),
    ("telemetry.image_max_side", IMAGE_MAX_SIDE),
    ("recording.image_rate", RECORDING_IMAGE_RATE),
    ("recording.flush_interval", FLUSH_INTERVAL),
    ("recording.jpeg_quality", JPEG_QUALITY),
    ("cameras.<name>.exposure", EXPOSURE),
    ("cameras.<name>.gain_db", GAIN_DB),
    ("cameras.<name>.frame_rate", FRAME_RATE),
    ("stages.<name>.baudrate", BAUDRATE),
    ("stages.<name>.axes.<axis>.channel", CHANNEL),
    ("stages.<name>.axes.<axis>.direction", DIRECTION),
    (f"stages.<name>.axes.<{_LINEAR}>.step", LINEAR_STEP),
    (f"stages.<name>.axes.<{_ROTARY}>.step", ROTARY_STEP),
    (f"stages.<name>.axes.<{_LINEAR}>.soft_min|soft_max", LINEAR_SOFT_LIMIT),
    (f"stages.<name>.axes.<{_ROTARY}>.soft_min|soft_max", ROTARY_SOFT_LIMIT),
    (f"stages.<name>.axes.<{_LINEAR}>.max_velocity", LINEAR_MAX_VELOCITY),
    (f"stages.<name>.axes.<{_ROTARY}>.max_velocity", ROTARY_MAX_VELOCITY),
    ("bodies.<name>.diameter", DIAMETER),
    ("bodies.<name>.length", LENGTH),
    ("sim.seed", SEED),
    ("sim.pose_noise", POSE_NOISE),
)


def default_text(spec: Spec) -> str:
    if spec.default is None:
        return "-" if isinstance(spec, Quantity | Integer) and spec.optional else "required"
    return spec.default if isinstance(spec, Quantity) else f"{spec.default:g}"


def reference() -> list[dict[str, str]]:
    """One row per key: ``key``, ``unit``, ``range``, ``default``, ``doc``."""
    return [
        {
            "key": key,
            "unit": spec.unit_text(),
            "range": spec.range_text(),
            "default": default_text(spec),
            "doc": spec.doc,
        }
        for key, spec in REFERENCE
    ]
