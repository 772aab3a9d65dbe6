"""The rig configuration a recording was made with, stored in the recording itself.

At start the recorder writes an MCAP metadata record ``microrig.config`` holding the text of
the configuration file and of its calibration file (:func:`config_metadata`), so a replay
rebuilds exactly what the daemon ran (:func:`recorded_config`), whatever those files hold
by then. Recordings made before this record existed only name the config's path (metadata
``microrig`` -> ``config``); for them the file at that path is used, and the replay says so.

It is the composition root's (``microrig run`` writes the record, ``microrig replay`` reads
it): it loads configurations, which only the layers above the sinks may do (the config loader
checks the telemetry's endpoints), so the recorder itself stays below it.
"""

from __future__ import annotations

import tempfile
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from daemon.config import ConfigError, load_config, parse_config
from daemon.config_schema import RigConfig

METADATA_NAME = "microrig.config"


def config_metadata(config: RigConfig) -> dict[str, str]:
    """The metadata record for ``config``: ``config_path`` and ``config_toml`` (its text; the
    built-in default config when it came from no file), and, when the calibration is a file,
    ``calibration_path`` and ``calibration_toml``."""
    out = {"config_path": str(config.source)}
    source = Path(config.source)
    if source.is_file():
        out["config_toml"] = source.read_text(encoding="utf-8")
    if isinstance(config.calibration, Path):
        out["calibration_path"] = str(config.calibration)
        out["calibration_toml"] = config.calibration.read_text(encoding="utf-8")
    return out


@dataclass(frozen=True)
class RecordedConfig:
    """``config`` as rebuilt; ``note`` says where it came from (for the report)."""

    config: RigConfig
    note: str


@contextmanager
def recorded_config(
    recording: Path, metadata: dict[str, dict[str, str]], override: str | None = None
) -> Iterator[RecordedConfig]:
    """The configuration to replay ``recording`` with: ``override`` (a path) when given, else
    the stored copy, else (old recordings) the file at the recorded path. The stored
    calibration is written to a temporary file that lives as long as the context, so build
    the vision inside it. ``metadata``: record name -> its key/value map. Raises ConfigError."""
    if override is not None:
        yield RecordedConfig(load_config(override), f"config from --config {override}")
        return
    stored = metadata.get(METADATA_NAME, {})
    if "config_toml" not in stored:
        path = metadata.get("microrig", {}).get("config")
        if path is None:
            raise ConfigError(f"{recording}: the recording names no configuration; pass --config")
        yield RecordedConfig(
            load_config(path),
            f"config read from {path} (the recording predates stored configs: that file may have changed)",
        )
        return
    original = stored.get("config_path", "<config>")
    source = f"{recording}: recorded copy of {original}"
    try:
        data = tomllib.loads(stored["config_toml"])
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from None
    base = Path(original).parent
    with tempfile.TemporaryDirectory(prefix="microrig-replay-") as tmp:
        if "calibration_toml" in stored:
            calibration = Path(tmp) / Path(stored.get("calibration_path", "calibration.toml")).name
            calibration.write_text(stored["calibration_toml"], encoding="utf-8")
            rig = data.get("rig")
            if not isinstance(rig, dict):
                raise ConfigError(f"{source}: rig: expected a table")
            rig["calibration"] = str(calibration)
        yield RecordedConfig(
            parse_config(data, source, base), f"config and calibration as recorded (from {original})"
        )
