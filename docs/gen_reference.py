"""The generated reference pages of the docs site, and the checks that keep the hand-written
pages honest. Everything here is read from the code, so the reference cannot drift from it:

* ``reference/cli.md``: every command and flag, from argparse (:func:`daemon.cli.main.build_parser`);
* ``reference/config.md``: every config key, from :data:`daemon.config_keys.REFERENCE` plus the
  keys it does not cover (:data:`OTHER_KEYS`); every key of the shipped configs must have a row;
* ``reference/telemetry.md``: zenoh keys, commands and replies (:mod:`daemon.telemetry`);
* ``reference/recording.md``: the MCAP channels and their JSON schemas (:mod:`daemon.recording`);
* ``reference/messages.md``: every hold, fault and refusal message with cause and fix. The
  message formats are taken from the source with :mod:`ast` (:func:`code_messages`); each must
  have a row of :data:`MESSAGES` and each row a format in the code.

Used two ways: as an MkDocs hook (``hooks:`` in mkdocs.yml; ``on_files`` adds the pages and fails
the build on a problem) and from the shell, ``python docs/gen_reference.py [--check | OUTDIR]``.
:func:`doc_problems` is the check that a page names only flags, commands and config keys that
exist.
"""

from __future__ import annotations

import argparse
import ast
import json
import re
import sys
import tomllib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
SHIPPED_CONFIGS = ("daemon/default_config.toml", "deploy/microrig.toml")
#: Source files whose hold / fault / refusal messages the troubleshooting table must cover.
MESSAGE_SOURCES = (
    "daemon/runtime/loop.py",
    "daemon/runtime/frame_watchdog.py",  # frames not fit to measure
    "daemon/runtime/pose_checks.py",  # stale poses, bodies lost, pose jumps
    "daemon/runtime/modes.py",
    "daemon/runtime/actuation.py",
    "daemon/runtime/control_adapter.py",  # posture goals refused
    "daemon/control/errors.py",  # goals refused by the controller
)
GAP = "…"  # what a message's variable part shows as, in the code's formats and in the table


# --- CLI -------------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    from daemon.cli.main import build_parser

    return build_parser()


def _subparsers(p: argparse.ArgumentParser) -> dict[str, tuple[argparse.ArgumentParser, str]]:
    """Sub-command name -> (its parser, its one-line help)."""
    out: dict[str, tuple[argparse.ArgumentParser, str]] = {}
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            for name, sub in action.choices.items():
                out[name] = (sub, helps.get(name, ""))
    return out


def commands() -> dict[tuple[str, ...], argparse.ArgumentParser]:
    """Every command path (``("devices", "probe")``; ``()`` is ``microrig`` itself) -> parser."""
    out: dict[tuple[str, ...], argparse.ArgumentParser] = {}

    def walk(p: argparse.ArgumentParser, path: tuple[str, ...]) -> None:
        out[path] = p
        for name, (sub, _) in _subparsers(p).items():
            walk(sub, (*path, name))

    walk(_parser(), ())
    return out


def flags_of(p: argparse.ArgumentParser) -> set[str]:
    return {s for a in p._actions for s in a.option_strings}


def _help(action: argparse.Action, prog: str) -> str:
    text = action.help or ""
    if text == argparse.SUPPRESS:
        return ""
    try:
        text = text % {**vars(action), "prog": prog}
    except (KeyError, TypeError, ValueError):
        pass
    return " ".join(text.split())


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def cli_page() -> str:
    from daemon.cli import main as cli_main

    lines = [
        "# Command line",
        "",
        "Generated from the argparse parser (`daemon.cli.main.build_parser()`); every command and flag",
        "of `microrig` is here. Quantity flags take units (`--duration \"20 s\"`, `--timeout \"500 ms\"`);",
        "a bare number is SI.",
        "",
        "## Exit codes",
        "",
        "| code | meaning |",
        "|---|---|",
    ]
    for code, name, meaning in (
        (0, "", "success"),
        (cli_main.EXIT_FAILURE, "EXIT_FAILURE", "a failure: device error, OS error (file, port, socket)"),
        (cli_main.EXIT_BAD_INPUT, "EXIT_BAD_INPUT", "bad input: usage, config, units, calibration file"),
        (cli_main.EXIT_INTERNAL, "EXIT_INTERNAL", "internal error (a bug); `MICRORIG_DEBUG=1`: traceback"),
        (cli_main.EXIT_INTERRUPTED, "EXIT_INTERRUPTED", "interrupted (Ctrl-C)"),
        (cli_main.EXIT_BROKEN_PIPE, "EXIT_BROKEN_PIPE", "stdout closed early (piped into head, say)"),
    ):
        lines.append(f"| {code} | {meaning}{f' (`{name}`)' if name else ''} |")
    lines.append("")
    parser = _parser()

    def walk(p: argparse.ArgumentParser, path: tuple[str, ...], summary: str) -> None:
        title = " ".join(("microrig", *path))
        lines.extend([f"## `{title}`", ""])
        if summary:
            lines.extend([summary[0].upper() + summary[1:], ""])
        if p.description and p.description != summary:
            lines.extend([" ".join(p.description.split()), ""])
        lines.extend(["```text", p.format_usage().strip(), "```", ""])
        rows = []
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction | argparse._HelpAction):
                continue
            name = ", ".join(f"`{s}`" for s in a.option_strings) or f"`{a.metavar or a.dest}` (positional)"
            if a.choices:
                value = " | ".join(f"`{c}`" for c in a.choices)
            elif a.nargs == 0:
                value = "flag"
            else:
                value = f"`{a.metavar or a.dest.upper()}`" + (" ..." if a.nargs in ("*", "+") else "")
            default = a.default
            shown = "" if default in (None, False, argparse.SUPPRESS) or a.nargs == 0 else f"`{default}`"
            rows.append(f"| {name} | {_cell(value)} | {_cell(shown)} | {_cell(_help(a, p.prog))} |")
        if rows:
            lines.extend(["| flag | value | default | meaning |", "|---|---|---|---|", *rows, ""])
        subs = _subparsers(p)
        if subs:
            lines.extend(["Sub-commands: " + ", ".join(f"`{n}`" for n in subs) + ".", ""])
        for name, (sub, text) in subs.items():
            walk(sub, (*path, name), text)

    walk(parser, (), parser.description or "")
    return "\n".join(lines) + "\n"


# --- config ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class OtherKey:
    """A config key that :data:`daemon.config_keys.REFERENCE` does not describe (strings,
    booleans, lists, tables): its type, default and meaning, read from :mod:`daemon.config`."""

    key: str
    type: str
    default: str
    doc: str


OTHER_KEYS: tuple[OtherKey, ...] = (
    OtherKey("rig.name", "string (A-Z a-z 0-9 _ -)", "required",
             "the rig's name: telemetry keys are `microrig/<name>/...`"),
    OtherKey("rig.calibration", "path or \"ground-truth\"", "required",
             "calibration TOML written by `microrig calibrate` (relative to the config file); "
             "\"ground-truth\" only with [sim]"),
    OtherKey("control.control_posture", "boolean", "false",
             "whether the controller drives b's two axis angles (goniometers) too"),
    OtherKey("telemetry.enabled", "boolean", "true", "serve zenoh telemetry and commands"),
    OtherKey("telemetry.listen", "list of zenoh endpoints", "[\"tcp/127.0.0.1:7447\"]",
             "where the daemon listens; off loopback needs security_file"),
    OtherKey("telemetry.security_file", "path", "-",
             "zenoh JSON5 with authentication, access control and connection limits "
             "(deploy/zenoh/daemon.json5 or daemon-mtls.json5)"),
    OtherKey("recording.path", "path", "-", "record every run here (left out: only with `--record`)"),
    OtherKey("recording.image_format", "\"png\" | \"jpeg\" | \"raw\"", "\"png\"",
             "recorded images: PNG lossless 16-bit, JPEG 8-bit lossy (~274 MB/h at 5 Hz), raw "
             "foxglove.RawImage; the shipped configs set jpeg"),
    OtherKey("foxglove.enabled", "boolean", "true", "serve the live Foxglove WebSocket view"),
    OtherKey("foxglove.listen", "\"HOST:PORT\"", "\"127.0.0.1:8765\"",
             "where the live view listens; off loopback needs allow_remote"),
    OtherKey("foxglove.allow_remote", "boolean", "false",
             "allow a listen address off loopback (the live view has no authentication)"),
    OtherKey("cameras.<name>.driver", "\"sim\" | \"aravis\" | \"replay\"", "required", "camera driver"),
    OtherKey("cameras.<name>.device", "string", "the camera's name",
             "Aravis device id or serial number, a replayed MCAP file, or the simulated camera"),
    OtherKey("cameras.<name>.roi", "[x, y, width, height] (px)", "full sensor",
             "region of interest in full-sensor unbinned pixels; 50 Hz needs one"),
    OtherKey("cameras.<name>.binning", "[h, v] integers 1-8", "[1, 1]", "pixel binning"),
    OtherKey("cameras.<name>.trigger", "\"free-run\" | \"software\" | \"line0\"-\"line3\"", "\"free-run\"",
             "acquisition trigger; \"software\": the loop triggers each frame"),
    OtherKey("stages.<name>.driver", "\"suruga-ds102\" | \"sigma-shot\" | \"micos-corvus\" | \"cia402\"",
             "required", "stage controller driver (drivers/registry.py)"),
    OtherKey("stages.<name>.port", "device path, pyserial URL, CAN channel or \"sim\"", "required",
             "where the controller is; \"sim\": its emulator (needs [sim])"),
    OtherKey("stages.<name>.options.<option>", "per driver", "the driver's",
             "keyword arguments of the driver's constructor, checked against it (e.g. servo = \"jog\")"),
    OtherKey("bodies.<name>.arm", "\"upper\" | \"lower\"", "required",
             "the arm that carries the body (upper: b, the controlled one)"),
    OtherKey("sim.cameras", "\"rendered\" | \"truth\"", "\"truth\"",
             "simulated cameras: rendered frames measured by daemon.vision, or ground-truth poses"),
    OtherKey("sim.start.<axis>", "quantity (m or rad)", "0",
             "start position of a rig axis in the simulated rig"),
)


def _key_regex(pattern: str) -> re.Pattern[str]:
    parts = []
    for seg in pattern.split("."):
        if seg.startswith("<") and seg.endswith(">"):
            inner = seg[1:-1]
            parts.append("[^.]+" if "|" not in inner else "(?:" + inner + ")")
        else:
            parts.append("(?:" + "|".join(map(re.escape, seg.split("|"))) + ")")
    return re.compile(r"\.".join(parts) + r"\Z")


def key_patterns() -> list[str]:
    from daemon.config_keys import REFERENCE

    return [k for k, _ in REFERENCE] + [o.key for o in OTHER_KEYS]


def known_key(key: str) -> bool:
    return any(_key_regex(p).match(key) for p in key_patterns())


def file_keys(path: Path) -> list[str]:
    """Every leaf key of a TOML file, dotted (tables of tables flattened, lists are leaves)."""
    out: list[str] = []

    def walk(data: dict[str, Any], prefix: str) -> None:
        for k, v in data.items():
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            else:
                out.append(prefix + k)

    walk(tomllib.loads(path.read_text()), "")
    return out


def uncovered_config_keys() -> list[str]:
    """``file: key`` for every key of a shipped config that the reference has no row for."""
    return [f"{rel}: {k}" for rel in SHIPPED_CONFIGS for k in file_keys(ROOT / rel) if not known_key(k)]


def config_page() -> str:
    from daemon.config_keys import reference

    lines = [
        "# Configuration keys",
        "",
        "Generated from `daemon/config_keys.py` (the same table `microrig config check` checks",
        "against, and `microrig config keys [--json]` prints) and, for the keys that are not",
        "numbers, from the list in `docs/gen_reference.py`. Lengths, angles, times, speeds and rates",
        "are quoted numbers with a unit (`\"985 um\"`, `\"2 mm/s\"`); only the gains and gain_db are",
        "bare numbers. Unknown keys are refused with a did-you-mean.",
        "",
        "## Checked quantities and numbers",
        "",
        "| key | unit | range | default | meaning |",
        "|---|---|---|---|---|",
    ]
    for row in reference():
        lines.append("| `{key}` | {unit} | {range} | {default} | {doc} |".format(
            **{k: _cell(v) for k, v in row.items()}))
    lines.extend(["", "## Other keys", "", "| key | type | default | meaning |", "|---|---|---|---|"])
    for o in OTHER_KEYS:
        lines.append(f"| `{o.key}` | {_cell(o.type)} | {_cell(o.default)} | {_cell(o.doc)} |")
    lines.extend(["", "## Keys of the shipped files", ""])
    for rel in SHIPPED_CONFIGS:
        keys = file_keys(ROOT / rel)
        lines.extend([f"`{rel}` sets: " + ", ".join(f"`{k}`" for k in keys) + ".", ""])
    return "\n".join(lines) + "\n"


# --- telemetry -------------------------------------------------------------------------------


def telemetry_page() -> str:
    from daemon.runtime.snapshot import CycleSnapshot
    from daemon.telemetry import commands, keys

    k = keys.RigKeys("RIG")
    lines = [
        "# Telemetry and commands (zenoh)",
        "",
        "Generated from `daemon/telemetry/keys.py` and `daemon/telemetry/commands.py`. Every key",
        f"is under `{k.prefix}/` (`RIG` = `[rig] name`). Payloads are UTF-8 JSON, SI units.",
        "",
        "| key | what |",
        "|---|---|",
        f"| `{k.state}` | one `CycleSnapshot` per cycle (schema in [Recording](recording.md)) |",
        f"| `{k.event}` | one `ModeEvent` per mode change or fault |",
        f"| `{k.image('CAMERA')}` | throttled, downsampled frames "
        "(`[telemetry] image_rate`, `image_max_side`) |",
    ]
    for name in keys.COMMAND_NAMES:
        lines.append(f"| `{k.command(name)}` | queryable: the `{name}` command (`microrig {name}`) |")
    lines.extend([
        "",
        "## Commands",
        "",
        f"A payload is at most {commands.MAX_PAYLOAD_BYTES} bytes. From `daemon/telemetry/commands.py`:",
        "",
        "```text",
        (commands.__doc__ or "").strip(),
        "```",
        "",
        "## How commands are served",
        "",
        *_serving_lines(),
        "",
        "## Replies",
        "",
        "Every reply is a JSON object with a boolean `ok`: `{\"ok\": true, \"mode\": ...}` (goal adds",
        "`goal`; status adds the fields below) or `{\"ok\": false, \"error\": \"...\"}`. The error texts",
        "are in [Messages](messages.md).",
        "",
        "## State fields (`CycleSnapshot`)",
        "",
        "| field | |",
        "|---|---|",
    ])
    import dataclasses

    for f in dataclasses.fields(CycleSnapshot):
        lines.append(f"| `{f.name}` | `{_cell(f.type)}` |")
    lines.append("")
    return "\n".join(lines) + "\n"


def _serving_lines() -> list[str]:
    """The serving rules with the defaults of ``TelemetryOptions`` (daemon/telemetry/server.py)."""
    from daemon.telemetry import commands, keys, server

    o = server.TelemetryOptions()
    now = sorted(server.IMMEDIATE_COMMANDS)
    ringed = [n for n in keys.COMMAND_NAMES if n not in server.IMMEDIATE_COMMANDS]
    return [
        "Generated from `daemon/telemetry/server.py`, with its defaults:",
        "",
        f"- {', '.join(f'`{n}`' for n in now)}: handled the moment they arrive.",
        f"- {', '.join(f'`{n}`' for n in ringed)}: wait in a ring of {o.query_ring} per command (past it the",
        "  oldest is dropped unanswered) and are served right after each cycle the loop publishes, in",
        f"  its idle time, for at most {o.serve_budget_s * 1e3:g} ms per cycle (every "
        f"{o.serve_idle_s * 1e3:g} ms while no loop runs):",
        "  a flood of them never interrupts a cycle. `status` is answered from the last cycle's",
        "  status without waiting for the loop.",
        f"- A payload over {commands.MAX_PAYLOAD_BYTES} bytes is refused before it is read.",
        f"- Each command is rate-limited to {o.rate_per_s:g} queries/s with bursts of {o.rate_burst},",
        "  for all clients together (zenoh gives the daemon no identity of the querier): past it the",
        "  reply is `rate limited: ...`. A flood of one command never costs another command's answers.",
        f"- A command the loop has not answered within {o.reply_timeout_s:g} s gets `timeout: ...`; past",
        f"  {o.max_pending} commands in flight, `busy: ...`.",
    ]


# --- recording -------------------------------------------------------------------------------


def recording_page() -> str:
    from daemon.recording import recorder, schemas
    from drivers import image_channel

    lines = [
        "# Recording channels",
        "",
        "Generated from `daemon/recording/recorder.py` (`TOPIC_SCHEMAS`) and",
        "`daemon/recording/schemas.py`. Messages are JSON (`"
        + schemas.MESSAGE_ENCODING + "`) with JSON schemas (`" + schemas.SCHEMA_ENCODING + "`), each",
        "schema stored once; log time = publish time = the cycle's wall time.",
        "",
        "| topic | schema |",
        "|---|---|",
    ]
    for topic, schema in recorder.TOPIC_SCHEMAS.items():
        lines.append(f"| `{topic}` | [`{schema}`](#{_anchor(schema)}) |")
    lines.append(
        f"| `{image_channel.topic_for('CAMERA')}` | "
        f"[`foxglove.CompressedImage`](#{_anchor('foxglove.CompressedImage')})"
        " (`image_format` png or jpeg), or `foxglove.RawImage` (raw) |"
    )
    lines.extend([
        "",
        "The MCAP metadata record `microrig.config` holds the text of the config and calibration",
        "files, so `microrig replay` can rebuild vision and control from the recording alone.",
        "",
    ])
    for name, schema in schemas.SCHEMAS.items():
        lines.extend([f"## {name}", "", "```json", json.dumps(schema, indent=1), "```", ""])
    return "\n".join(lines) + "\n"


def _anchor(title: str) -> str:
    return re.sub(r"[^a-z0-9_-]", "", title.lower())


# --- messages (troubleshooting) ---------------------------------------------------------------


@dataclass(frozen=True)
class Message:
    """A row of the troubleshooting table. ``text``: the message with ``…`` for its variable
    parts, exactly as :func:`code_messages` reads it from the source."""

    text: str
    effect: str
    cause: str
    fix: str


_HOLD = "hold (ends by itself once healthy for `auto_resume_after`)"
_LATCHED = "hold, latched (only a granted `microrig resume` ends it)"
_REFUSED = "command refused; nothing changes"
_RESUME = "resume refused; nothing changes"

MESSAGES: tuple[Message, ...] = (
    # camera and vision hazards (transient)
    Message("camera … fault: …", _HOLD, "the camera driver latched a fault (acquisition error, link lost)",
            "check the camera's cable and power; `microrig devices cameras`; the fault text names the cause"),
    Message("no frame from camera …", _HOLD, "no frame has arrived yet from that camera",
            "at start: wait; later: the camera stopped (cable, power, trigger line); "
            "check `[cameras.<name>] trigger`"),
    Message("stale frame from camera … (… ms old)", _HOLD,
            "the newest frame is older than `[limits] stale_after` (default 2 periods)",
            "a camera slower than the loop: lower `[loop] period` or raise `frame_rate` (needs an ROI); "
            "an overloaded PC: see Performance"),
    Message("frozen frame from camera … (frame … for … ms)", _HOLD,
            "the same frame id keeps coming back: the camera stopped acquiring",
            "restart acquisition (restart the daemon); check the trigger and the cable"),
    Message("frozen frame from camera … (identical pixels for … ms)", _HOLD,
            "new frame ids but identical pixels: a stalled sensor or a replay stuck on one frame",
            "check exposure and the camera; for replay, the recording's images"),
    Message("camera trigger failed: …: …", _HOLD, "the software trigger could not be sent",
            "check the camera link; `microrig devices cameras`"),
    Message("vision failed: …: …", _HOLD, "an exception in vision (a bug or an unusable image)",
            "keep the recording and report it; check focus and exposure meanwhile"),
    Message("rejected measurement: …", _HOLD,
            "vision refused its own measurement (too few edges, views disagree, a hidden part that cannot "
            "be carried); the text says which",
            "check focus, exposure and lighting; keep the parts in both views"),
    Message("rejected measurement: …; …", _HOLD,
            "a part hidden in one view could not be carried from the other "
            "(it is not where its stages put it)",
            "move it back into both views; recalibrate if it happens at rest (`microrig calibrate --check`)"),
    Message("stale pose (… ms old)", _HOLD, "the last full measurement is older than `stale_after`",
            "as for a stale frame: the loop or the cameras are too slow"),
    Message("body … not measured (out of view or occluded)", _HOLD,
            "a body left the cameras' ROI or is hidden in both views",
            "jog it back into view (`microrig devices move`); widen `roi`; goals out of view are refused"),
    Message("pose jump of body …: … um in one cycle", _HOLD,
            "a pose moved more than `[limits] max_pose_jump` in one cycle: a misdetection or a knock",
            "check the images (Foxglove); if the part really moved, it resumes by itself"),
    # geometry, control, stages
    Message("geometry failed: …: …", _LATCHED, "an exception in the distance computation (a bug)",
            "keep the recording, report it, then `microrig resume`"),
    Message("separation …-… … um below the hard minimum … um", _LATCHED,
            "two bodies came closer than `[limits] hard_min_separation`",
            "look at the rig; jog them apart by hand (`microrig devices move`), then resume; "
            "if the rig was servoing, lower the gains or widen `control.margin`"),
    Message("device refused the command: …", "hold, latched (an operator-type stop)",
            "a stage controller refused a velocity command (a soft limit, LimitError, or an error reply)",
            "read the text: a soft limit means the goal is beyond `soft_min`/`soft_max`; "
            "then `microrig resume`"),
    Message("control step failed: …: …", "fault (only `microrig resume` leaves it)",
            "an exception in the control law (a bug)",
            "keep the recording, report it, then `microrig resume`"),
    Message("device fault on …: …", _LATCHED,
            "a controller latched an error: timeout, garbled or NG reply, wrong device (table below)",
            "fix the cause the text names, then `microrig resume` (granted after fresh healthy readings)"),
    Message("device fault on …: link down (reconnecting)", _LATCHED,
            "the controller's port went away (unplugged, powered off); the driver keeps reconnecting",
            "plug it back in or power it on; once reconnected, `microrig resume`"),
    Message("… reports no axis …", _LATCHED, "the controller does not report an axis the config names",
            "check `channel` in `[stages.<name>.axes.<axis>]` and the controller's axis count "
            "(`microrig devices probe`)"),
    Message("axis … does not follow its commands (asked for …, moved … in … s): stuck?", _LATCHED,
            "an axis moved far less than commanded: jammed, stalled motor, motor power off",
            "free the axis, jog it at least 1 um (`microrig devices move`), then `microrig resume`"),
    Message("stale state of axis … on … (… ms old)", _HOLD,
            "no reading of the axis for `[limits] stage_stale_after`: a slow or busy controller",
            "check the link's baud rate and latency; a transient stall resumes by itself"),
    Message("axis … hit its … limit switch", _LATCHED, "a hardware limit switch tripped",
            "jog the axis off the switch (`microrig devices move`, opposite direction), then resume"),
    # mode transitions (events)
    Message("operator stop", "hold, latched", "`microrig stop`",
            "`microrig resume` (a new goal is kept, and waits for it)"),
    Message("operator e-stop", "estop: every axis stopped at once",
            "`microrig estop` or `microrig estop --local`", "make the rig safe, then `microrig resume`"),
    Message("new goal", "running", "a goal was accepted", "-"),
    Message("goal set but …", "hold", "a goal was accepted while a hazard was present",
            "the hazard's own row; the goal is kept"),
    Message("operator resume", "running", "a granted resume with a goal", "-"),
    Message("operator resume (no goal)", "idle", "a granted resume without a goal", "-"),
    Message("recovered: healthy for … cycles", "running", "a transient hold ended by itself", "-"),
    Message("faults cleared", "event only (mode unchanged)", "the hazards of a hold cleared", "-"),
    # refused commands
    Message("rig is in …: resume first", _REFUSED, "a goal while in estop or fault",
            "`microrig resume` first"),
    Message("body … not measured yet: goal refused", _REFUSED, "the controlled body b has not been seen yet",
            "wait for the first measurement; check both cameras see b"),
    Message("goal refused: …", _REFUSED,
            "`GoalOutOfViewError`: the goal would take a body out of a camera's measurable field "
            "(or further out); `PostureRefusedError`: the kinematics cannot reach the posture",
            "choose a goal nearer the middle of both views, or move the ROIs; another posture"),
    Message("goal refused: a posture was given but posture control is off (control.control_posture = false, "
            "or the rig has no arx/ary goniometers)", _REFUSED,
            "`--posture` while `[control] control_posture = false`",
            "leave out `--posture`, or set `control_posture = true` on a rig with goniometers"),
    Message("goal refused: posture (…, …) deg is outside the angles' range (alpha in -90..90 deg, "
            "beta in -180..180 deg)", _REFUSED, "a posture outside the angles' range", "a posture within it"),
    Message("goal refused: the posture needs … at … deg, outside its soft limits …..… deg", _REFUSED,
            "the goniometers would have to leave their soft limits",
            "a smaller posture change, or wider `soft_min`/`soft_max` on arx/ary if the stage allows"),
    Message("goal rejected: body b would be … … (clearance … um, margin r = … um)", _REFUSED,
            "`GoalRejectedError`: the goal lies inside an obstacle or inside its repulsion margin",
            "a goal at least `control.margin` clear of every other body"),
    Message("unknown command …", _REFUSED, "a command the loop does not know (a client bug)", "-"),
    Message("daemon is stopping", _REFUSED, "the daemon is shutting down", "wait for it to restart"),
    # resume refusals
    Message("cannot resume: …", _RESUME, "a hazard persists (named after the colon)",
            "fix that hazard (its row) and resume again"),
    Message("cannot resume: device fault on … persists", _RESUME,
            "a controller's fault came back during the health check", "fix the device fault first"),
    Message("resume cancelled: the rig went to …", _RESUME, "the mode changed during the health check",
            "resume again once the new cause is fixed"),
    Message("resume cancelled by an e-stop", _RESUME, "an e-stop arrived during the health check", "-"),
    Message("resume cancelled by a stop", _RESUME, "a stop arrived during the health check", "-"),
    Message("no fresh healthy readings within … s (…)", _RESUME,
            "a controller did not give 2 healthy readings over >= 100 ms within 1.5 s of the request",
            "check the controllers named after the colon (link, power, baud rate); resume again"),
    Message("axis … was found stuck and has not moved since: free it and jog it "
            "with the controller's own jog keys before resuming (the daemon holds its port)", _RESUME,
            "a stuck axis at rest cannot show it is free",
            "free it, jog it >= 1 um with the controller's keys (not `microrig devices move`: the "
            "daemon holds the port), resume"),
    Message("device fault on … persists: …", _RESUME, "the controller reported a new error after the request",
            "fix the cause the text names"),
    Message("axis … is at its … limit switch", _RESUME, "an axis still sits on a limit switch",
            "jog it off the switch first"),
)

#: The drivers' exception classes (drivers/errors.py): cause and fix of a ``device fault on``.
DEVICE_ERRORS: dict[str, tuple[str, str]] = {
    "DeviceError": ("base class: any driver error", "the message names the device and the cause"),
    "DeviceTimeoutError": ("no answer in time: wrong port, controller off, cable",
                           "`microrig devices probe --driver D --port P`; check power and cable"),
    "ProtocolError": ("a reply that does not parse, or an NG / error code",
                      "check the driver matches the controller; read the reply bytes in the message"),
    "GarbledReplyError": ("noise: \"garbled reply: reply to X is noise at N baud\"",
                          "set `baudrate` to the controller's; check the cable and its ground"),
    "LimitError": ("a move beyond `soft_min`/`soft_max` or `max_velocity`, or a limit switch",
                   "stay within the soft limits; jog off a switch"),
    "NotConfiguredError": ("a call in the wrong lifecycle state (a bug in the caller)", "report it"),
    "LifecycleError": ("a transition (configure, activate, deactivate) asked for in a state "
                       "without it; nothing was done",
                       "close the device and build a new one; if the daemon did it, report it"),
    "WrongDeviceError": ("the device on the port is not the configured one (identity check)",
                         "fix the udev link or `port`; `microrig devices probe` prints the identity"),
    "DisconnectedError": ("port, bus or camera went away", "replug; the driver reconnects by itself"),
    "StuckAxisError": ("the driver saw an axis stop short of its increment", "free it, jog it, resume"),
}


def _templates(node: ast.AST) -> list[str]:
    """The message formats a string expression can give, variable parts as ``…``."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]
    if isinstance(node, ast.JoinedStr):
        return ["".join(v.value if isinstance(v, ast.Constant) else GAP for v in node.values)]
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
        left, right = _templates(node.left) or [GAP], _templates(node.right) or [GAP]
        return [a + b for a in left for b in right]
    if isinstance(node, ast.IfExp):
        return _templates(node.body) + _templates(node.orelse)
    return []


#: Calls that take a reason, and which positional argument it is.
_REASON_CALLS = {"Hazard": 1, "on_stop": 0, "on_fault": 0, "on_estop": 0, "_apply_fault": 0, "_go": 1,
                 "ModeError": 0, "GoalOutOfViewError": 0, "PostureRefusedError": 0, "error_reply": 0,
                 "_emit": 2, "__init__": 0}


def code_messages() -> dict[str, str]:
    """Every hold, fault, event and refusal format in :data:`MESSAGE_SOURCES` -> ``file:line``."""
    found: dict[str, str] = {}
    for rel in MESSAGE_SOURCES:
        for text, where in messages_in_source((ROOT / rel).read_text(), rel).items():
            found.setdefault(text, where)
    return found


def messages_in_source(source: str, rel: str) -> dict[str, str]:
    """The message formats of one source file (``rel`` names it) -> ``file:line``."""
    found: dict[str, str] = {}
    tree = ast.parse(source, rel)
    for node in ast.walk(tree):
        texts: list[str] = []
        if isinstance(node, ast.Call):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", None)
            at = _REASON_CALLS.get(name or "")
            if at is not None and len(node.args) > at:
                texts = _templates(node.args[at])
        elif isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "reason" for t in node.targets):
            texts = _templates(node.value)  # reason = ... then passed on by name
        elif isinstance(node, ast.FunctionDef) and node.name in ("on_stop", "on_estop"):
            texts = [t for d in node.args.defaults for t in _templates(d)]
        elif isinstance(node, ast.Return) and rel.endswith("actuation.py") and node.value is not None:
            value = node.value
            if isinstance(value, ast.Tuple) and len(value.elts) == 2:
                first = value.elts[0]
                if isinstance(first, ast.Constant) and first.value is False:
                    texts = _templates(value.elts[1])
            elif not isinstance(value, ast.Constant):
                texts = _templates(value)
        for text in texts:
            if re.search(r"[A-Za-z]{3}", text) and not text.startswith(GAP + ":"):
                found.setdefault(text, f"{rel}:{getattr(node, 'lineno', 0)}")
    return found


def message_problems() -> list[str]:
    from drivers import errors

    rows = {m.text for m in MESSAGES}
    code = code_messages()
    problems = [f"{where}: message {text!r} has no row in docs/gen_reference.py MESSAGES"
                for text, where in code.items() if text not in rows]
    problems += [f"MESSAGES row {text!r} matches no message in the code" for text in rows if text not in code]
    base = errors.DeviceError
    classes = {n for n, c in vars(errors).items() if isinstance(c, type) and issubclass(c, base)}
    rows_of = set(DEVICE_ERRORS)
    problems += [f"drivers/errors.py: {n} has no row in DEVICE_ERRORS" for n in sorted(classes - rows_of)]
    problems += [f"DEVICE_ERRORS row {n} is no class of drivers/errors.py" for n in sorted(rows_of - classes)]
    return problems


def messages_page() -> str:
    from drivers import errors

    code = code_messages()
    lines = [
        "# Messages: holds, faults, refusals",
        "",
        "The troubleshooting table. Every message the loop puts in an event (`microrig watch`,",
        "`/microrig/event`, the journal's `STATUS=`), or in a refused command's reply, is here: the",
        "formats are read from the source (`…` is a variable part), and the docs build fails when one",
        "has no row. A hold with several hazards joins their messages with `; `.",
        "",
        "| message | what happens | cause | fix | source |",
        "|---|---|---|---|---|",
    ]
    for m in MESSAGES:
        where = code.get(m.text, "")
        cells = " | ".join(_cell(x) for x in (m.effect, m.cause, m.fix))
        lines.append(f"| `{_cell(m.text)}` | {cells} | `{where}` |")
    lines.extend([
        "",
        "## Device errors",
        "",
        "The text after `device fault on NAME:` is a driver exception's message (`drivers/errors.py`),",
        "which names the device and the cause.",
        "",
        "| exception | meaning | cause | fix |",
        "|---|---|---|---|",
    ])
    for name, (cause, fix) in DEVICE_ERRORS.items():
        doc = " ".join((getattr(errors, name).__doc__ or "").split())
        lines.append(f"| `{name}` | {_cell(doc)} | {_cell(cause)} | {_cell(fix)} |")
    lines.append("")
    return "\n".join(lines) + "\n"


# --- checks of the hand-written pages ----------------------------------------------------------

_SECTIONS = ("rig", "loop", "limits", "control", "telemetry", "recording", "foxglove", "cameras",
             "stages", "bodies", "sim")
_DOTTED = re.compile(r"(?<![\w./:$-])(?:" + "|".join(_SECTIONS) + r")\.[A-Za-z_<][\w<>|.-]*[\w>]")
_BRACKETED = re.compile(r"\[((?:" + "|".join(_SECTIONS) + r")(?:\.[\w<>|-]+)*)\] ([A-Za-z_]\w*)")
_INVOCATION = re.compile(r"(?<![\w/.:=@-])microrig((?: +[a-z][\w-]*)*)(.*)")
_INVOCATION_START = re.compile(r"(?<![\w/.:=@-])microrig(?= +[a-z])")
_FLAG = re.compile(r"(?<![\w-])--[a-z][\w-]*")
_FILE_SUFFIX = re.compile(r"\.(py|md|toml|json5?|sh|service|rules|sysusers|mcap|pem|html|txt)$")


def _code_segments(text: str) -> Iterator[str]:
    """Inline code spans and the lines of fenced code blocks (where commands and keys are named)."""
    fence = False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fence = not fence
            continue
        if fence:
            yield line
        else:
            yield from re.findall(r"`([^`]+)`", line)


def _check_invocations(segment: str, cmds: dict[tuple[str, ...], argparse.ArgumentParser],
                       all_flags: set[str]) -> list[str]:
    problems = []
    for part in re.split(r"\s*(?:\||;|&&|#)\s*", segment):
        part = part.strip().removeprefix("$ ").removeprefix("sudo ")
        starts = [m.start() for m in _INVOCATION_START.finditer(part)]
        m = _INVOCATION.match(part, starts[-1]) if starts else None  # sudo -u microrig microrig ...
        if m is None:
            if part.startswith("--"):
                problems += [f"flag {f}" for f in _FLAG.findall(part) if f not in all_flags]
            continue
        words = m.group(1).split()
        path: tuple[str, ...] = ()
        for w in words:
            if (*path, w) in cmds:
                path = (*path, w)
            elif path == () or any(len(p) > len(path) and p[: len(path)] == path for p in cmds):
                if path == () or not _takes_positionals(cmds[path]):
                    problems.append(f"command microrig {' '.join((*path, w))}")
                break
            else:
                break
        flags = flags_of(cmds[path])
        problems += [f"flag {f} of microrig {' '.join(path)}".rstrip() for f in _FLAG.findall(part)
                     if f not in flags]
    return problems


def _takes_positionals(p: argparse.ArgumentParser) -> bool:
    return any(not a.option_strings and not isinstance(a, argparse._SubParsersAction) for a in p._actions)


def doc_problems(pages: Iterable[tuple[str, str]]) -> list[str]:
    """``name: problem`` for every command, flag or config key a page names that does not exist.
    ``pages``: (name, markdown text). Commands and flags count in code (inline or fenced); config
    keys anywhere, as ``[section] key`` or ``section.key``."""
    cmds = commands()
    all_flags = set().union(*(flags_of(p) for p in cmds.values()))
    problems = []
    for name, text in pages:
        found: list[str] = []
        for segment in _code_segments(text):
            found += _check_invocations(segment, cmds, all_flags)
        for key in _DOTTED.findall(text):
            key = key.rstrip(".")
            if _FILE_SUFFIX.search(key) or re.search(r"\.[A-Z]", key) and not key.startswith("control."):
                continue  # a file, or a schema name such as foxglove.CompressedImage
            if not known_key(key) and not _is_table(key):
                found.append(f"config key {key}")
        for table, key in _BRACKETED.findall(text):
            if not known_key(f"{table}.{key}"):
                found.append(f"config key [{table}] {key}")
        problems += [f"{name}: names {p}, which does not exist" for p in dict.fromkeys(found)]
    return problems


def _is_table(key: str) -> bool:
    """``stages.upper`` or ``cameras.<name>``: a table, a prefix of some key."""
    n = key.count(".") + 1
    return any(
        p.count(".") + 1 > n and _key_regex(".".join(p.split(".")[:n])).match(key) for p in key_patterns()
    )


# --- modules ---------------------------------------------------------------------------------

MODULE_PACKAGES = ("daemon", "drivers", "sim_backends", "calibration")


def modules_page() -> str:
    """Every module with the first paragraph of its docstring: where to read on. The long
    derivations stay in the docstrings, next to the code."""
    lines = [
        "# Modules",
        "",
        "Every module of the packages, with the first paragraph of its docstring (read from the",
        "source). The derivations and protocol tables are in the docstrings themselves; open the",
        "file to read on.",
        "",
    ]
    for package in MODULE_PACKAGES:
        lines.extend([f"## `{package}`", "", "| module | what it is for |", "|---|---|"])
        for path in sorted((ROOT / package).rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            doc = ast.get_docstring(ast.parse(path.read_text(), str(path))) or ""
            first = " ".join(doc.split("\n\n")[0].split())
            lines.append(f"| `{path.relative_to(ROOT)}` | {_cell(first)} |")
        lines.append("")
    return "\n".join(lines) + "\n"


# --- pages, hook, main --------------------------------------------------------------------------

GENERATED: dict[str, Any] = {
    "reference/cli.md": cli_page,
    "reference/config.md": config_page,
    "reference/telemetry.md": telemetry_page,
    "reference/recording.md": recording_page,
    "reference/messages.md": messages_page,
    "reference/modules.md": modules_page,
}


def generated_pages() -> dict[str, str]:
    return {name: make() for name, make in GENERATED.items()}


def all_problems(pages: Iterable[tuple[str, str]]) -> list[str]:
    keys = [f"reference: {k} has no row" for k in uncovered_config_keys()]
    return message_problems() + keys + doc_problems(pages)


def on_files(files: Any, config: Any) -> Any:
    """MkDocs hook: add the generated pages; fail the build on any problem."""
    from mkdocs.exceptions import PluginError
    from mkdocs.structure.files import File

    pages = [(f.src_uri, f.content_string) for f in files.documentation_pages()]
    readme = ROOT / "README.md"
    pages.append(("README.md", readme.read_text()))
    problems = all_problems(pages)
    if problems:
        raise PluginError("docs: " + "\n  ".join(["problems found:", *problems]))
    for name, text in generated_pages().items():
        files.append(File.generated(config, name, content=text))
    return files


def main(argv: list[str]) -> int:
    if argv == ["--check"]:
        docs = Path(__file__).resolve().parent
        pages = [(str(p.relative_to(docs)), p.read_text()) for p in sorted(docs.rglob("*.md"))]
        pages.append(("README.md", (ROOT / "README.md").read_text()))
        problems = all_problems(pages)
        print("\n".join(problems) or "docs: no problems")
        return 1 if problems else 0
    if len(argv) != 1:
        print("usage: python docs/gen_reference.py --check | OUTDIR", file=sys.stderr)
        return 2
    out = Path(argv[0])
    for name, text in generated_pages().items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
