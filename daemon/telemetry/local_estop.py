"""The local e-stop: a Unix datagram socket that puts the loop in estop, whatever the network.

zenoh's accept queue can be kept full by anyone who can open TCP connections to the daemon
(issue 19 §3), so an e-stop sent over zenoh may never get a session. This path needs none: the
daemon serves a Unix datagram socket in a thread of its own, created with mode 0660 and, when
the group exists, group ``microrig``, so only the service user and that group's members can
write to it. A datagram ``estop`` (a trailing newline is fine: ``echo estop | socat -
UNIX-SENDTO:/run/microrig/estop.sock``) submits :class:`~daemon.runtime.snapshot.EStop` to the
loop's command inbox, the same path as a zenoh ``estop``, and the loop's reply goes back as one
JSON datagram to the sender, when it bound an address (:func:`send_estop` does).

Datagrams, not a stream: there is no accept queue and no connection to hold open, so nothing a
local process does to the socket can keep a later e-stop out; each datagram stands alone.

Where: ``$MICRORIG_ESTOP_SOCKET``, else ``$RUNTIME_DIRECTORY/estop.sock`` (systemd sets it for
``RuntimeDirectory=microrig``: ``/run/microrig/estop.sock``), else
``$XDG_RUNTIME_DIR/microrig/estop.sock``, else ``/tmp/microrig-<uid>/estop.sock``
(:func:`default_socket_path`). A network e-stop, this one included, is not a safety-rated
e-stop: the rig needs a hardware one that cuts the stage drives' power.
"""

from __future__ import annotations

import argparse
import grp
import json
import logging
import os
import socket
import stat
import struct
import sys
import threading
import time
from collections.abc import Mapping
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from daemon.runtime.snapshot import Command, EStop

_logger = logging.getLogger(__name__)

SOCKET_NAME = "estop.sock"
SOCKET_MODE = 0o660
DEFAULT_GROUP = "microrig"
SYSTEM_SOCKET = Path("/run/microrig") / SOCKET_NAME
MAX_DATAGRAM = 256  # "estop\n" and room to spare; longer datagrams are refused, not parsed
_UCRED = struct.Struct("iII")  # struct ucred: pid, uid, gid (SCM_CREDENTIALS)


class LocalEstopError(OSError):
    """The local e-stop socket cannot be served or reached (the message names the path)."""


class Inbox(Protocol):
    """What the server needs of the loop: ``CommandInbox.submit``."""

    def submit(self, command: Command) -> Future[dict[str, Any]]: ...


def default_socket_path(env: Mapping[str, str] | None = None) -> Path:
    """Where the daemon serves the socket by default (see the module docstring)."""
    env = os.environ if env is None else env
    if env.get("MICRORIG_ESTOP_SOCKET"):
        return Path(env["MICRORIG_ESTOP_SOCKET"])
    if env.get("RUNTIME_DIRECTORY"):  # systemd: the first of RuntimeDirectory=
        return Path(env["RUNTIME_DIRECTORY"].split(":")[0]) / SOCKET_NAME
    if env.get("XDG_RUNTIME_DIR"):
        return Path(env["XDG_RUNTIME_DIR"]) / "microrig" / SOCKET_NAME
    return Path(f"/tmp/microrig-{os.getuid()}") / SOCKET_NAME


def client_socket_path(env: Mapping[str, str] | None = None) -> Path:
    """Where ``microrig estop --local`` looks without ``--socket``: ``$MICRORIG_ESTOP_SOCKET``,
    else the service's socket when it exists, else this user's default."""
    env = os.environ if env is None else env
    if env.get("MICRORIG_ESTOP_SOCKET"):
        return Path(env["MICRORIG_ESTOP_SOCKET"])
    if SYSTEM_SOCKET.exists():
        return SYSTEM_SOCKET
    return default_socket_path(env)


@dataclass
class LocalEstopStats:
    estops: int = 0
    refused: int = 0  # datagrams that were not "estop"
    last_sender_uid: int | None = None


class LocalEstopServer:
    """Serves the socket at ``path`` in a daemon thread: ``start()`` / ``close()`` (or a
    ``with`` block). ``reply_timeout_s``: how long to wait for the loop's answer; a full inbox
    is retried until then, so a command flood cannot refuse the e-stop."""

    def __init__(
        self,
        path: Path,
        inbox: Inbox,
        group: str | None = DEFAULT_GROUP,
        reply_timeout_s: float = 1.0,
    ) -> None:
        self.path = Path(path)
        self.group = group
        self.reply_timeout_s = reply_timeout_s
        self.stats = LocalEstopStats()
        self._inbox = inbox
        self._sock: socket.socket | None = None
        self._inode: tuple[int, int] | None = None
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()

    # --- lifecycle ---------------------------------------------------------------------

    def start(self) -> None:
        if self._sock is not None:
            raise RuntimeError("LocalEstopServer already started")
        self._prepare_path()
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        # Bind under a temporary name, set mode and group, then rename into place: the socket
        # is never reachable with the process umask's looser mode (umask is process-wide, so
        # changing it around bind would race the other threads).
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            tmp.unlink(missing_ok=True)
            sock.bind(str(tmp))
            os.chmod(tmp, SOCKET_MODE)
            self._set_group(tmp)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
            sock.settimeout(0.2)  # so close() is noticed promptly
            bound = os.stat(tmp)
            os.replace(tmp, self.path)
        except OSError as err:
            sock.close()
            tmp.unlink(missing_ok=True)
            raise LocalEstopError(f"local e-stop socket {self.path}: {err.strerror or err}") from err
        self._sock = sock
        self._inode = (bound.st_dev, bound.st_ino)
        self._thread = threading.Thread(target=self._serve, name="microrig-local-estop", daemon=True)
        self._thread.start()
        _logger.info("local e-stop on %s", self.path)

    def close(self) -> None:
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self._sock is not None:
            try:
                if self._is_ours():
                    self.path.unlink()
            except OSError:
                pass
            self._sock.close()
            self._sock = None

    def __enter__(self) -> LocalEstopServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- setting up the path --------------------------------------------------------------

    def _prepare_path(self) -> None:
        """Make the directory (0750, group as the socket's, when we create it) and clear a
        socket a dead daemon left. A live one, a non-socket file, or a directory that another
        user owns (someone else's ``/tmp/microrig-<uid>``) is an error."""
        directory = self.path.parent
        try:
            if not directory.is_dir():
                directory.mkdir(mode=0o750, parents=True, exist_ok=True)
                self._set_group(directory)
            owner = directory.stat().st_uid
        except OSError as err:
            raise LocalEstopError(f"local e-stop socket {self.path}: cannot make {directory}: "
                                  f"{err.strerror or err}") from err
        if owner not in (os.getuid(), 0):
            raise LocalEstopError(f"local e-stop socket {self.path}: {directory} belongs to uid {owner}, "
                                  "not to this user or root")
        try:
            mode = self.path.lstat().st_mode
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(mode):
            raise LocalEstopError(f"local e-stop socket {self.path}: exists and is not a socket")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            probe.connect(str(self.path))
        except ConnectionRefusedError:
            self.path.unlink(missing_ok=True)  # stale: nobody is serving it
            return
        except OSError as err:
            raise LocalEstopError(f"local e-stop socket {self.path}: {err.strerror or err}") from err
        finally:
            probe.close()
        raise LocalEstopError(f"local e-stop socket {self.path}: another daemon is serving it")

    def _set_group(self, path: Path) -> None:
        if self.group is None:
            return
        try:
            gid = grp.getgrnam(self.group).gr_gid
        except KeyError:
            return  # no such group (a development machine): owner only, mode 0660
        os.chown(path, -1, gid)

    def _is_ours(self) -> bool:
        """The path still names the socket we bound (not one a later daemon bound there)."""
        try:
            now = os.stat(self.path)
        except OSError:
            return False
        return (now.st_dev, now.st_ino) == self._inode

    # --- serving -------------------------------------------------------------------------

    def _serve(self) -> None:
        assert self._sock is not None
        ancillary = socket.CMSG_SPACE(_UCRED.size)
        while not self._stopping.is_set():
            try:
                data, anc, flags, sender = self._sock.recvmsg(MAX_DATAGRAM + 1, ancillary)
            except TimeoutError:
                continue
            except OSError as err:
                if self._stopping.is_set():
                    return
                _logger.warning("local e-stop socket %s: %s", self.path, err)
                time.sleep(0.05)
                continue
            uid = _sender_uid(anc)
            reply = self._handle(data, flags, uid)
            if sender:  # an unbound sender gets no reply
                try:
                    self._sock.sendto(json.dumps(reply).encode(), sender)
                except OSError as err:  # the sender went away: the e-stop stands anyway
                    _logger.info("local e-stop reply to %r not sent: %s", sender, err)

    def _handle(self, data: bytes, flags: int, uid: int | None) -> dict[str, Any]:
        word = data.strip().decode("ascii", "replace") if len(data) <= MAX_DATAGRAM else None
        if word != "estop" or flags & socket.MSG_TRUNC:
            self.stats.refused += 1
            shown = "a datagram over 256 bytes" if word is None else repr(word[:40])
            return {"ok": False, "error": f"expected 'estop', got {shown}"}
        self.stats.estops += 1
        self.stats.last_sender_uid = uid
        _logger.warning("local e-stop from uid %s", "?" if uid is None else uid)
        return self._estop()

    def _estop(self) -> dict[str, Any]:
        deadline = time.monotonic() + self.reply_timeout_s
        while True:
            future = self._inbox.submit(EStop())
            try:
                reply = future.result(timeout=max(0.0, deadline - time.monotonic()))
            except FutureTimeout:
                return {"ok": False, "error": f"the loop did not answer within {self.reply_timeout_s:g} s"}
            busy = not reply.get("ok") and str(reply.get("error", "")).startswith("busy")
            if not busy or time.monotonic() >= deadline:
                return reply
            time.sleep(0.005)  # the inbox is full of other commands: it drains every cycle


def _sender_uid(ancillary: list[tuple[int, int, bytes]]) -> int | None:
    for level, kind, payload in ancillary:
        if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS and len(payload) >= _UCRED.size:
            return int(_UCRED.unpack_from(payload)[1])
    return None


def send_estop(path: Path, timeout_s: float = 2.0) -> dict[str, Any]:
    """Send ``estop`` to the daemon's socket at ``path`` and return its JSON reply. Raises
    :class:`LocalEstopError` with the reason (no socket, no permission, no daemon, no reply)."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
    try:
        sock.bind("")  # Linux autobind: an abstract address, so the daemon can reply
        sock.settimeout(timeout_s)
        try:
            sock.sendto(b"estop\n", str(path))
        except FileNotFoundError as err:
            raise LocalEstopError(f"local e-stop socket {path}: no such socket (is the daemon running "
                                  "here? --socket PATH)") from err
        except PermissionError as err:
            raise LocalEstopError(f"local e-stop socket {path}: permission denied (only the service user "
                                  f"and group {DEFAULT_GROUP} may use it)") from err
        except ConnectionRefusedError as err:
            raise LocalEstopError(f"local e-stop socket {path}: no daemon serves it (left by a "
                                  "stopped one)") from err
        except OSError as err:
            raise LocalEstopError(f"local e-stop socket {path}: {err.strerror or err}") from err
        try:
            data = sock.recv(4096)
        except TimeoutError as err:
            raise LocalEstopError(f"local e-stop socket {path}: sent, but no reply within {timeout_s:g} s "
                                  "(the e-stop may still have been taken: check the daemon)") from err
    finally:
        sock.close()
    try:
        reply = json.loads(data)
    except ValueError:
        reply = None
    if not isinstance(reply, dict) or not isinstance(reply.get("ok"), bool):
        raise LocalEstopError(f"local e-stop socket {path}: unexpected reply {data[:80]!r}")
    return reply


def estop_reply_line(path: Path, timeout_s: float) -> tuple[int, str]:
    """``microrig estop --local``'s exit code and its one line (for stdout when 0, else
    stderr, after ``microrig estop: ``)."""
    try:
        reply = send_estop(path, timeout_s)
    except LocalEstopError as err:
        return 1, str(err)
    if not reply["ok"]:
        return 1, f"refused by the daemon: {reply.get('error', 'no reason given')}"
    return 0, f"estop (local, {path}): ok; mode {reply.get('mode', '?')}"


def fast_estop_command(argv: list[str]) -> int | None:
    """``microrig estop --local [--socket PATH] [--timeout S]`` without building the whole CLI
    (which imports numba, OpenCV and zenoh: over a second), so the e-stop leaves at once.
    ``None`` for any other command line: the full CLI handles it (and its errors)."""
    if argv[:1] != ["estop"] or "--local" not in argv:
        return None
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--local", action="store_true")
    parser.add_argument("--socket", type=Path)
    parser.add_argument("--timeout", type=float, default=5.0)
    try:
        args, extra = parser.parse_known_args(argv[1:])
    except SystemExit:
        return None
    if extra or not args.timeout > 0:
        return None
    code, line = estop_reply_line(args.socket or client_socket_path(), args.timeout)
    print(line if code == 0 else f"microrig estop: {line}", file=sys.stdout if code == 0 else sys.stderr)
    return code


__all__ = [
    "DEFAULT_GROUP",
    "LocalEstopError",
    "LocalEstopServer",
    "LocalEstopStats",
    "SOCKET_MODE",
    "client_socket_path",
    "default_socket_path",
    "estop_reply_line",
    "fast_estop_command",
    "send_estop",
]
