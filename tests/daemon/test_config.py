"""The rig configuration: the embedded default, clear errors naming file and key, unknown keys
refused, units; a fuzz of the loader (any TOML -> a config or a ConfigError)."""

from __future__ import annotations

import copy
import datetime as dt
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daemon.config import ConfigError, default_config_path, load_config, parse_config, parse_config_text
from daemon.vision.calibration_file import Calibration, CameraCalibration, save_calibration
from daemon.vision.camera_model import default_rig_cameras
from tests.depth import examples

DEFAULT = tomllib.loads(default_config_path().read_text())
# The default names its calibration file relative to the package; copies written elsewhere use
# the simulated rig's own models instead.
DEFAULT["rig"]["calibration"] = "ground-truth"


def write(tmp_path: Path, data: dict, name: str = "rig.toml") -> Path:
    path = tmp_path / name
    path.write_text(tomli_w.dumps(data))
    return path


def edited(**changes) -> dict:
    """The default document with ``changes`` applied: ``"a.b.c": value`` (None deletes)."""
    data = copy.deepcopy(DEFAULT)
    for dotted, value in changes.items():
        *parents, last = dotted.split("__")
        node = data
        for key in parents:
            node = node.setdefault(key, {})
        if value is None:
            node.pop(last, None)
        else:
            node[last] = value
    return data


def error_of(data: dict, tmp_path: Path) -> str:
    path = write(tmp_path, data)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    for line in message.splitlines():  # every problem names the file and the line: "file:12: key: ..."
        assert line.startswith(f"{path}:") and line.split(":")[1].isdigit(), message
    return message


def test_embedded_default_is_the_simulated_paper_rig() -> None:
    config = load_config()
    assert config.rig_name == "sim" and config.is_simulated
    assert config.bodies["a"].diameter_m == pytest.approx(985e-6)
    assert config.bodies["b"].arm == "upper" and math.isinf(config.bodies["b"].length_m)
    assert config.control.margin_m == pytest.approx(700e-6)
    assert config.control.K_pp == (0.3,) * 5 and config.control.K_rs == (0.3,) * 3
    assert config.loop.period_s == pytest.approx(0.02)
    assert config.axes["bx"].steps_per_unit == pytest.approx(2e6)
    assert config.axes["bx"].max_velocity == pytest.approx(1e-3)
    assert config.sim.start_axes["bx"] == pytest.approx(-1619e-6)
    assert config.telemetry.listen == ("tcp/127.0.0.1:7447",)


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"rig__nme": "x"}, "rig.nme: unknown key; did you mean 'name'?"),
        ({"rig__name": None}, "rig.name: missing (required)"),
        ({"loop__period": "20 parsecs"}, "loop.period: unknown time unit 'parsecs'"),
        ({"loop__period": "20 s"}, "loop.period: '20 s' is outside the plausible range 1 ms to 500 ms"),
        (
            {"bodies__a__diameter": "-1 mm"},
            "bodies.a.diameter: '-1 mm' is outside the plausible range 1 um to 10 mm",
        ),
        ({"bodies__a__arm": "middle"}, "bodies.a.arm: expected one of upper, lower, got 'middle'"),
        ({"stages__upper__axes__bx__soft_min": "7 mm"}, "stages.upper.axes.bx.soft_max: must be greater"),
        ({"stages__upper__axes__bx__max_velocity": "1 mm/parsec"}, "stages.upper.axes.bx.max_velocity"),
        ({"stages__upper__axes__bq": {"channel": 4}}, "stages.upper.axes.bq: unknown rig axis"),
        ({"stages__upper__axes__by__channel": 1}, "stages.upper.axes.by.channel: channel 1 already used"),
        ({"stages__upper__driver": "acme-9000"}, "stages.upper.driver: expected one of"),
        (
            {
                "stages__lift": {
                    "driver": "micos-corvus",
                    "port": "sim",
                    "axes": {"bx": DEFAULT["stages"]["upper"]["axes"]["bx"]},
                }
            },
            "axis already bound to stage 'upper'",
        ),
        ({"cameras__i__roi": [0, 0, 0, 10]}, "cameras.i.roi: expected [x, y, width, height]"),
        ({"cameras__j": None}, "cameras: at least two cameras"),
        ({"cameras__i__driver": "aravis"}, "cameras.i.driver: a [sim] rig uses only 'sim' cameras"),
        ({"control__K_pp": [1, 2]}, "control.K_pp: expected one number or a list of 5"),
        ({"control__margin": "10 um"}, "limits.hard_min_separation: must be smaller than control.margin"),
        ({"telemetry__listen": ["tcp/0.0.0.0:7447"]}, "telemetry.listen: 'tcp/0.0.0.0:7447' is off loopback"),
        ({"telemetry__listen": ["carrier-pigeon"]}, "telemetry.listen: endpoint 'carrier-pigeon'"),
        ({"sim__start__bx": "9 mm"}, "sim.start.bx: outside its soft limits"),
        ({"sim": None}, "cameras.i.driver: 'sim' cameras need a [sim] table"),
        ({"bodies__c": {"arm": "upper", "diameter": "1 mm"}}, "exactly one body on the upper arm"),
        ({"rig__calibration": "nowhere.toml"}, "rig.calibration: no such file"),
    ],
)
def test_errors_name_the_key_and_what_was_expected(changes, needle, tmp_path: Path) -> None:
    assert needle in error_of(edited(**changes), tmp_path)


def test_ground_truth_calibration_needs_the_simulator(tmp_path: Path) -> None:
    data = edited(sim=None)
    for cam in data["cameras"].values():
        cam["driver"] = "aravis"
    for stage in data["stages"].values():
        stage["port"] = "/dev/ttyUSB0"
    assert "rig.calibration: 'ground-truth' is only for the simulated rig" in error_of(data, tmp_path)


def write_calibration(path: Path, names: tuple[str, ...]) -> Path:
    cams = {
        n: CameraCalibration(m, 0.01, 0.02, 27) for n, m in zip(names, default_rig_cameras(), strict=False)
    }
    return save_calibration(Calibration("sim", dt.datetime(2026, 1, 1, tzinfo=dt.UTC), cams), path)


def test_calibration_path_is_relative_to_the_config_file(tmp_path: Path) -> None:
    write_calibration(tmp_path / "calib.toml", ("i", "j"))
    config = load_config(write(tmp_path, edited(rig__calibration="calib.toml")))
    assert config.calibration == tmp_path / "calib.toml"


def test_calibration_must_load_and_cover_every_camera(tmp_path: Path) -> None:
    (tmp_path / "junk.toml").write_text("schema_version = 'x'\n")
    assert "rig.calibration: " in error_of(edited(rig__calibration="junk.toml"), tmp_path)
    write_calibration(tmp_path / "one.toml", ("i", "k"))
    message = error_of(edited(rig__calibration="one.toml"), tmp_path)
    assert "has no camera 'j' (it has i, k)" in message


def test_rates_and_units_are_parsed_through_daemon_units() -> None:
    data = edited(stages__upper__axes__bx__max_velocity="1.2 um/ms", limits__stale_after="60 ms")
    config = parse_config(data)
    assert config.axes["bx"].max_velocity == pytest.approx(1.2e-3)
    assert config.limits.stale_after_s == pytest.approx(0.06)


def test_rotary_axes_take_angles(tmp_path: Path) -> None:
    data = edited(
        stages__yaw=None,
        stages__rot={
            "driver": "sigma-shot",
            "port": "sim",
            "axes": {
                "arz": {
                    "channel": 1,
                    "step": "0.0025 deg",
                    "soft_min": "-90 deg",
                    "soft_max": "90 deg",
                    "max_velocity": "10 deg/s",
                }
            },
        }
    )
    axis = load_config(write(tmp_path, data)).axes["arz"]
    assert axis.kind == "rotary"
    assert axis.soft_max == pytest.approx(math.pi / 2)
    assert axis.max_velocity == pytest.approx(math.radians(10))


def test_bad_toml_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match=r"^x.toml:1: not valid TOML"):
        parse_config_text("[rig\nname = ", "x.toml")


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "absent.toml")


def test_config_check_cli(tmp_path: Path) -> None:
    ok = subprocess.run([sys.executable, "-m", "daemon", "config", "check"], capture_output=True, text=True)
    assert ok.returncode == 0 and "OK: rig 'sim'" in ok.stdout
    bad = write(tmp_path, edited(rig__colour="red"))
    res = subprocess.run(
        [sys.executable, "-m", "daemon", "config", "check", str(bad)], capture_output=True, text=True
    )
    assert res.returncode == 1
    assert res.stderr.strip().splitlines() == [
        f"microrig config: {bad}:4: rig.colour: unknown key ([rig] takes calibration, name)"
    ]


# --- fuzz -----------------------------------------------------------------------------------

scalars = st.one_of(
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.sampled_from(["985 um", "20 ms", "1 mm/s", "-3 deg", "sim", "inf", "nan um", "tcp/127.0.0.1:1", "/s"]),
)
values = st.recursive(
    scalars,
    lambda children: st.one_of(
        st.lists(children, max_size=5), st.dictionaries(st.text(max_size=8), children, max_size=4)
    ),
    max_leaves=12,
)


def _paths(node: object, prefix: tuple = ()) -> list[tuple]:
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out.extend(_paths(v, (*prefix, k)))
    return out


ALL_PATHS = _paths(DEFAULT)


@settings(max_examples=examples(300), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(ALL_PATHS), values), min_size=1, max_size=3))
def test_fuzz_mutated_default_gives_a_config_or_a_config_error(mutations) -> None:
    data = copy.deepcopy(DEFAULT)
    for path, value in mutations:
        node = data
        for key in path[:-1]:
            if not isinstance(node, dict) or key not in node:
                break
            node = node[key]
        else:
            if isinstance(node, dict):
                node[path[-1]] = value
    try:
        parse_config(data, "fuzz.toml", Path("/nonexistent"))
    except ConfigError as err:
        assert str(err).startswith("fuzz.toml: ")


@settings(max_examples=examples(200), deadline=None)
@given(st.dictionaries(st.text(max_size=8), values, max_size=6))
def test_fuzz_any_document_gives_a_config_error(data) -> None:
    with pytest.raises(ConfigError):
        parse_config(data, "fuzz.toml")


@settings(max_examples=examples(200), deadline=None)
@given(st.text(max_size=200))
def test_fuzz_any_text_gives_a_config_or_a_config_error(text: str) -> None:
    try:
        parse_config_text(text, "fuzz.toml")
    except ConfigError:
        pass
