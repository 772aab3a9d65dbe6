"""``microrig config check`` catches what a lab types carelessly (issue 14 section 2, issue 19
section 6): wrong dimensions, numbers without units, implausible values, unknown driver options,
values a driver or the simulator would refuse only at ``run``; every problem at once, each with
its file, line and key."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from daemon import config_keys
from daemon.cli.main import main as microrig
from daemon.config import ConfigError, default_config_path, parse_config_text
from daemon.config_schema import SIM_STAGE_DRIVERS
from drivers.registry import driver_names, driver_options

DEFAULT_TEXT = default_config_path().read_text()


def edit(old: str, new: str, text: str = DEFAULT_TEXT) -> str:
    """``text`` with the first ``old`` replaced (the test fails if ``old`` is not there)."""
    assert old in text, old
    return text.replace(old, new, 1)


def line_of(text: str, fragment: str) -> int:
    """The 1-based line of ``text`` where ``fragment`` first occurs (the test's own reference)."""
    return text[: text.index(fragment)].count("\n") + 1


def check(tmp_path: Path, text: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str], Path]:
    """Run ``microrig config check`` on ``text`` written next to a copy of the default's
    calibration: (exit code, stderr lines, the file)."""
    shutil.copy(default_config_path().with_name("sim_calibration.toml"), tmp_path)
    path = tmp_path / "rig.toml"
    path.write_text(text)
    code = microrig(["config", "check", str(path)])
    return code, capsys.readouterr().err.strip().splitlines(), path


SENSOR = "cameras.i.roi"
# (id, old, new, the key blamed, words the message must hold). Before this work 17 of these 20
# passed `config check` and "misspelled" blamed the wrong key ('control.margin: missing');
# "stuck-1e308" and "angle-as-length" were already refused and are kept as regressions.
CASES = [
    # issue 19: accepted and run silently with safety-weakening values
    (
        "stale-1-min",
        '# stale_after = "60 ms"',
        'stale_after = "1 min"',
        "limits.stale_after",
        "1 ms to 500 ms",
    ),
    ("jump-1-m", 'max_pose_jump = "300 um"', 'max_pose_jump = "1 m"', "limits.max_pose_jump", "1 um to 1 mm"),
    ("gain-1e308", "K_pp = 0.3", "K_pp = 1e308", "control.K_pp", "0 to 10 1/s"),
    ("rd-1e308", "K_rd = 0.02", "K_rd = 1e308", "control.K_rd", "0 to 1"),
    ("stuck-1e308", "stuck_gain = 0.5", "stuck_gain = 1e308", "control.stuck_gain", "0 to 5"),
    # issue 19: a traceback at run
    (
        "roi-beyond-sensor",
        "roi = [480, 160, 1520, 1240]",
        "roi = [480, 160, 2400, 1240]",
        SENSOR,
        "2448x2050",
    ),
    # issue 14: wrong dimension, or a quoted number without a unit, taken as SI
    (
        "speed-as-length",
        'max_velocity = "1 mm/s"',
        'max_velocity = "1 mm"',
        "stages.upper.axes.bx.max_velocity",
        "is a length, expected a speed",
    ),
    ("margin-no-unit", 'margin = "700 um"', 'margin = "700"', "control.margin", "has no unit"),
    (
        "soft-max-no-unit",
        'soft_max = "6 mm"',
        'soft_max = "6"',
        "stages.upper.axes.bx.soft_max",
        "has no unit",
    ),
    ("margin-bare-si", 'margin = "700 um"', "margin = 0.0007", "control.margin", "has no unit"),
    (
        "angle-as-length",
        'diameter = "985 um"',
        'diameter = "985 deg"',
        "bodies.a.diameter",
        "is an angle, expected a length",
    ),
    # issue 14: failed only at run (unexpected keyword argument)
    (
        "unknown-option",
        "[stages.upper.axes.bx]",
        "[stages.upper.options]\nnosuch_option = 3\n[stages.upper.axes.bx]",
        "stages.upper.options.nosuch_option",
        "not an option of the suruga-ds102 driver; it takes baudrate (int",
    ),
    (
        "option-type",
        "[stages.upper.axes.bx]",
        '[stages.upper.options]\ntimeout = "fast"\n[stages.upper.axes.bx]',
        "stages.upper.options.timeout",
        "expected float, got 'fast'",
    ),
    # failed only at run: the driver or the simulator refuses them when the rig starts
    ("ds102-channel", "channel = 3", "channel = 9", "stages.upper.axes.bz.channel", "channel 9 not in 1..6"),
    (
        "corvus-channel",
        "[stages.lift.axes.az]\nchannel = 1",
        "[stages.lift.axes.az]\nchannel = 4",
        "stages.lift.axes.az.channel",
        "channel 4",
    ),
    ("no-emulator", 'driver = "micos-corvus"', 'driver = "cia402"', "stages.lift.port", "no cia402 emulator"),
    (
        "roi-vs-binning",
        "roi = [480, 160, 1520, 1240]",
        "roi = [480, 160, 1521, 1240]",
        SENSOR,
        "multiples of binning 2x2",
    ),
    (
        "sim-trigger-line",
        'trigger = "software"',
        'trigger = "line1"',
        "cameras.i.trigger",
        "no trigger lines",
    ),
    ("rendered-binning", "binning = [2, 2]", "binning = [2, 1]", "cameras.i.binning", "bin squarely"),
    # issue 14: a misspelled key sent the user to the wrong line
    ("misspelled", 'margin = "700 um"', 'margn = "700 um"', "control.margn", "did you mean 'margin'?"),
    # issue 18: the live view has no authentication; recorded image encodings
    (
        "foxglove-off-loopback",
        'listen = "127.0.0.1:8765"',
        'listen = "0.0.0.0:8765"',
        "foxglove.listen",
        "allow_remote = true",
    ),
    ("fox-port", 'listen = "127.0.0.1:8765"', 'listen = "127.0.0.1:http"', "foxglove.listen", "not a number"),
    ("image-format", 'image_format = "jpeg"', 'image_format = "jpg"', "recording.image_format", "'jpeg'?"),
    ("jpeg-quality", "jpeg_quality = 75", "jpeg_quality = 101", "recording.jpeg_quality", "1 to 100"),
]


@pytest.mark.parametrize(("old", "new", "key", "needle"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_config_check_refuses_naming_file_line_and_key(old, new, key, needle, tmp_path, capsys) -> None:
    text = edit(old, new)
    code, err, path = check(tmp_path, text, capsys)
    assert code == 1, err
    assert len(err) == 1, err  # one mistake, one problem
    name = key.rsplit(".", 1)[-1]
    edited_lines = [ln for ln in new.splitlines() if ln.startswith(name)]
    # The edited line, or (blamed on a key near the edit) None: that line is checked below.
    line = line_of(text, edited_lines[0]) if edited_lines else None
    prefix = f"microrig config: {path}:"
    assert err[0].startswith(prefix), err
    where, _, rest = err[0].removeprefix(prefix).partition(": ")
    assert where.isdigit() and (line is None or int(where) == line), (err, line)
    assert rest.startswith(f"{key}: "), err
    assert needle in rest, err
    # ... and the line named holds that key (or its table, for a key left out)
    named = text.splitlines()[int(where) - 1]
    assert named.startswith(name) or named.startswith("["), (named, key)


def test_default_configs_still_pass(tmp_path, capsys) -> None:
    code, err, _ = check(tmp_path, DEFAULT_TEXT, capsys)
    assert code == 0, err


def test_every_problem_is_reported_at_once_in_file_order(tmp_path, capsys) -> None:
    edits = [
        ('max_pose_jump = "300 um"', 'max_pose_jump = "1 m"', "limits.max_pose_jump"),
        ("K_pp = 0.3", "K_pp = 1e308", "control.K_pp"),
        ('margin = "700 um"', 'margn = "700 um"', "control.margn"),
        ('exposure = "2 ms"', 'exposure = "2"', "cameras.i.exposure"),
        ('max_velocity = "1 mm/s"', 'max_velocity = "1 mm"', "stages.upper.axes.bx.max_velocity"),
        ('diameter = "985 um"', 'diameter = "985 rad"', "bodies.a.diameter"),
        ('pose_noise = "0.2 um"', 'pose_noise = "0.2 um/s"', "sim.pose_noise"),
    ]
    text = DEFAULT_TEXT
    for old, new, _ in edits:
        text = edit(old, new, text)
    code, err, path = check(tmp_path, text, capsys)
    assert code == 1
    expected = [(line_of(text, new), key) for _, new, key in edits]
    got = []
    for k, line in enumerate(err):
        line = line.removeprefix("microrig config: ") if k == 0 else line
        number, key = line.removeprefix(f"{path}:").split(": ")[:2]
        got.append((int(number), key))
    assert got == expected


def test_problems_carry_their_fields() -> None:
    text = edit("K_pp = 0.3", 'K_pp = "3 mm"')
    with pytest.raises(ConfigError) as info:
        parse_config_text(text, "lab.toml", default_config_path().parent)
    (problem,) = info.value.problems
    assert (problem.source, problem.key, problem.line) == (
        "lab.toml",
        "control.K_pp",
        line_of(text, "K_pp ="),
    )
    assert "is a length" in problem.message and str(problem) == str(info.value)


def test_config_check_json(tmp_path, capsys) -> None:
    shutil.copy(default_config_path().with_name("sim_calibration.toml"), tmp_path)
    bad = tmp_path / "rig.toml"
    bad.write_text(edit('max_pose_jump = "300 um"', 'max_pose_jump = "1 m"'))
    assert microrig(["config", "check", "--json", str(bad)]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is False
    assert out["problems"] == [
        {
            "source": str(bad),
            "key": "limits.max_pose_jump",
            "message": "'1 m' is outside the plausible range 1 um to 1 mm",
            "line": line_of(bad.read_text(), "max_pose_jump"),
        }
    ]
    assert microrig(["config", "check", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is True and out["rig"] == "sim" and out["axes"][:3] == ["bx", "by", "bz"]


def test_a_declared_option_with_its_type_is_accepted_and_passed_on() -> None:
    text = edit(
        "[stages.upper.axes.bx]",
        "[stages.upper.options]\ntimeout = 0.25\nservo = 'increment'\n[stages.upper.axes.bx]",
    )
    config = parse_config_text(text, "x.toml", default_config_path().parent)
    assert config.stages["upper"].options == {"timeout": 0.25, "servo": "increment"}


@pytest.mark.parametrize("driver", driver_names())
def test_every_driver_declares_typed_options(driver) -> None:
    options = driver_options(driver)
    assert "port" not in options and "axes" not in options
    assert options, f"{driver}: no options found"
    for option in options.values():
        assert option.describe() and "any value" not in option.describe(), option  # every option is typed


def test_sim_stage_drivers_are_the_emulated_ones() -> None:
    from sim_backends.emulators.catalog import EMULATORS

    assert set(SIM_STAGE_DRIVERS) == set(EMULATORS)


def test_every_key_reference_is_consistent() -> None:
    """Every documented default lies in its documented range, and `config keys` lists them all."""
    for key, spec in config_keys.REFERENCE:
        lo, hi = spec.bounds if not isinstance(spec, config_keys.Integer) else (spec.lo, spec.hi)
        assert lo <= hi, key
        default = getattr(spec, "default_si", spec.default)
        assert default is None or lo <= default <= hi, key
        assert spec.doc, key


def test_config_keys_lists_every_key(capsys) -> None:
    assert microrig(["config", "keys", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["key"] for r in rows] == [key for key, _ in config_keys.REFERENCE]
    period = rows[0]
    assert period == {
        "key": "loop.period",
        "unit": "time (s, ms, us, min)",
        "range": "1 ms to 500 ms",
        "default": "20 ms",
        "doc": config_keys.PERIOD.doc,
    }


def test_the_gains_alone_take_bare_numbers() -> None:
    """A bare number is SI only where the key's documentation says so: the gains."""
    config = parse_config_text(edit("K_pp = 0.3", 'K_pp = "0.3 1/s"'), "x.toml", default_config_path().parent)
    assert config.control.K_pp == pytest.approx((0.3,) * 5)
    with pytest.raises(ConfigError, match=r"control.K_pd: expected a bare number in 1"):
        parse_config_text(edit("K_pd = 0.002", 'K_pd = "0.002 s"'), "x.toml", default_config_path().parent)
    assert math.isclose(config.control.K_pd[0], 0.002)


def test_ground_truth_rois_are_checked_against_the_simulated_sensors(tmp_path, capsys) -> None:
    """With calibration = "ground-truth" the sensors are the simulator's own (2448x2050 for i):
    `config check` refuses an ROI beyond them, as it does for a calibration file's sensors."""
    text = edit('calibration = "sim_calibration.toml"', 'calibration = "ground-truth"')
    assert check(tmp_path, text, capsys)[0] == 0
    text = edit("roi = [480, 160, 1520, 1240]", "roi = [480, 160, 1520, 1900]", text)
    code, err, path = check(tmp_path, text, capsys)
    assert code == 1
    assert err == [
        f"microrig config: {path}:{line_of(text, 'roi = [480, 160, 1520, 1900]')}: cameras.i.roi: "
        "ROI 1520x1900+480+160 leaves the 2448x2050 sensor of the simulated camera "
        "(x + width <= 2448, y + height <= 2050)"
    ]


def test_a_remote_live_view_needs_allow_remote() -> None:
    text = edit('listen = "127.0.0.1:8765"', 'listen = "0.0.0.0:8765"')
    base = default_config_path().parent
    config = parse_config_text(edit("allow_remote = false", "allow_remote = true", text), "rig.toml", base)
    assert (config.foxglove.listen, config.foxglove.allow_remote) == ("0.0.0.0:8765", True)
    assert parse_config_text(DEFAULT_TEXT, "rig.toml", base).recording.image_format == "jpeg"
