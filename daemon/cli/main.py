"""Entry point of the ``microrig`` console script.

Each subcommand group lives in its own module under :mod:`daemon.cli` and exposes
``register(subparsers)``, which adds its parsers and sets ``func`` on them; ``func(args)``
returns the process exit code. A module is imported only when listed here.

One handler here turns every expected failure into one line on stderr and an exit code, never
a traceback (issue 14 §3):

====  ==========================================================================================
0     success
1     a failure: device error, OS error (file, port, socket), a command's own :class:`CliError`
2     bad input: usage (argparse), configuration, units, calibration file
70    internal error (a bug): one line; ``MICRORIG_DEBUG=1`` shows the traceback
130   interrupted (SIGINT / Ctrl-C)
141   stdout closed early (``| head``): quiet, like a process ended by SIGPIPE
====  ==========================================================================================
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from daemon.version import version_string

# Modules that add subcommands, in the order they appear in ``microrig --help``.
COMMAND_MODULES: tuple[str, ...] = (
    "daemon.cli.distance_cmd",
    "daemon.cli.simulate_cmd",
    "daemon.cli.config_cmd",
    "daemon.cli.run_cmd",
    "daemon.cli.client_cmd",
    "daemon.cli.replay_cmd",
    "daemon.cli.devices_cmd",
    "daemon.cli.vision_cmd",
    "daemon.cli.calibrate_cmd",
    "daemon.cli.warmup_cmd",
)

EXIT_FAILURE = 1
EXIT_BAD_INPUT = 2
EXIT_INTERNAL = 70
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141

# Expected error types, by (module, class): looked up in sys.modules only, since an exception of
# a class whose module was never imported cannot have been raised (and --version stays fast).
_BAD_INPUT_ERRORS: tuple[tuple[str, str], ...] = (
    ("daemon.config_schema", "ConfigError"),
    ("daemon.units", "UnitError"),
    ("daemon.vision.calibration_file", "CalibrationFileError"),
    ("daemon.telemetry.session", "TelemetryConfigError"),
)
_FAILURE_ERRORS: tuple[tuple[str, str], ...] = (
    ("drivers.errors", "DeviceError"),
    ("daemon.recording.reader", "RecordingError"),
    ("daemon.telemetry.client", "ClientError"),
    ("daemon.runtime.assemble", "RigStartError"),
)


class CliError(Exception):
    """A failure to report as one clear line (no traceback) with a non-zero exit code."""

    def __init__(self, message: str, exit_code: int = EXIT_FAILURE) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="microrig",
        description="Control daemon of the microscope micro-assembly rig.",
    )
    parser.add_argument("--version", action=_VersionAction, help="print the version (git commit) and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


class _VersionAction(argparse.Action):
    """Like argparse's ``version`` action, but asks git only when the flag is given."""

    def __init__(self, option_strings: list[str], dest: str, help: str | None = None) -> None:
        super().__init__(option_strings, argparse.SUPPRESS, nargs=0, default=argparse.SUPPRESS, help=help)

    def __call__(self, parser: argparse.ArgumentParser, *args: object, **kwargs: object) -> None:
        print(f"microrig {version_string()}")
        parser.exit()


def ensure_writable_caches(environ: dict[str, str] | os._Environ[str] = os.environ) -> Path | None:
    """Point the caches at a writable place when the home directory is not writable (the
    service user, cron, ``HOME=/nonexistent``): matplotlib (``MPLCONFIGDIR``), numba
    (``NUMBA_CACHE_DIR``: its fallback, ``~/.cache``, fails at import when the package tree is
    read-only) and anything XDG-aware (``XDG_CACHE_HOME``). Variables already set are kept.
    Must run before numba or matplotlib is imported. Returns the directory chosen, or None."""
    try:
        home = environ.get("HOME") or str(Path.home())
    except (RuntimeError, KeyError):  # no HOME and no passwd entry for this uid
        home = ""
    if home and _writable_dir(Path(home)):
        return None
    xdg = environ.get("XDG_CACHE_HOME")
    if xdg and _writable_dir(Path(xdg)):
        base = Path(xdg) / "microrig"
    else:
        base = Path(tempfile.gettempdir()) / f"microrig-cache-{os.getuid()}"
    try:
        base.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError:
        return None  # nowhere to cache: the libraries' own fallbacks apply
    if not _writable_dir(base) or base.stat().st_uid != os.getuid():
        return None  # someone else's directory in /tmp: do not use it
    environ.setdefault("XDG_CACHE_HOME", str(base))
    environ.setdefault("MPLCONFIGDIR", str(base / "matplotlib"))
    environ.setdefault("NUMBA_CACHE_DIR", str(base / "numba"))
    return base


def _writable_dir(path: Path) -> bool:
    return path.is_dir() and os.access(path, os.W_OK | os.X_OK)


_startup: Any = None  # the StartupExtender of `microrig run` under systemd, see _early_startup


def _early_startup(argv: list[str]) -> None:
    """Under systemd (``NOTIFY_SOCKET`` set), ``microrig run`` keeps the start timeout ahead
    from its first moment: importing the commands alone compiles the geometry kernel's eager
    signature on a cold numba cache (~20 s on 2 cores), before ``run`` is reached."""
    global _startup
    command = next((a for a in argv if not a.startswith("-")), None)
    if command != "run" or not os.environ.get("NOTIFY_SOCKET"):
        return
    from daemon.runtime.sdnotify import SdNotifier, StartupExtender

    _startup = StartupExtender(SdNotifier())
    _startup.start("starting: loading the code (a cold numba cache compiles kernels)")


def take_startup() -> Any:
    """The extender :func:`_early_startup` started (once), or None."""
    global _startup
    started, _startup = _startup, None
    return started


def main(argv: list[str] | None = None) -> int:
    ensure_writable_caches()
    command = "microrig"
    argv = sys.argv[1:] if argv is None else argv
    try:
        if argv == ["--version"]:  # without importing every command (numba, geometry): 0.1 s, not 2
            print(f"microrig {version_string()}")
            code = 0
        elif (fast := _fast_local_estop(argv)) is not None:
            code = fast
        else:
            _early_startup(argv)
            args = build_parser().parse_args(argv)
            command = f"microrig {args.command}"
            code = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler, not at exit
        return code
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except KeyboardInterrupt:
        print(f"{command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except CliError as err:
        print(f"{command}: {err}", file=sys.stderr)
        return err.exit_code
    except Exception as err:  # noqa: BLE001 - the one place that turns errors into exit codes
        return _report(command, err)


def _fast_local_estop(argv: list[str]) -> int | None:
    """``estop --local`` leaves at once, without importing every command (an e-stop must not
    wait ~2 s for numba and OpenCV); None for any other command line."""
    if argv[:1] != ["estop"] or "--local" not in argv:
        return None
    from daemon.telemetry.local_estop import fast_estop_command

    return fast_estop_command(argv)


def _report(command: str, err: Exception) -> int:
    if isinstance(err, _types(_BAD_INPUT_ERRORS)):
        code = EXIT_BAD_INPUT
    elif isinstance(err, (OSError, *_types(_FAILURE_ERRORS))):
        code = EXIT_FAILURE
    else:
        if os.environ.get("MICRORIG_DEBUG"):
            raise err
        print(
            f"{command}: internal error: {type(err).__name__}: {err} "
            "(a bug; MICRORIG_DEBUG=1 shows the traceback)",
            file=sys.stderr,
        )
        return EXIT_INTERNAL
    print(f"{command}: {_one_line(err)}", file=sys.stderr)
    return code


def _types(names: tuple[tuple[str, str], ...]) -> tuple[type, ...]:
    # Only the libraries already imported can have raised their errors: none is imported here.
    found = (getattr(sys.modules.get(module), name, None) for module, name in names)
    return tuple(t for t in found if isinstance(t, type))


def _one_line(err: BaseException) -> str:
    if isinstance(err, OSError) and err.strerror and err.filename is not None:
        return f"{err.filename}: {err.strerror}"
    return " ".join(str(err).split()) or type(err).__name__


def _silence_stdout() -> None:
    """After EPIPE: point stdout at /dev/null so the interpreter's final flush is quiet."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    sys.exit(main())
