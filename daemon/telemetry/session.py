"""zenoh configurations of the daemon (a listening peer) and of the CLI (a client).

The daemon listens exactly on the endpoints it is given (default :data:`DEFAULT_ENDPOINT`,
loopback), with multicast scouting off and no outgoing connections; whatever a security file
says about ``mode``, ``listen``, ``connect`` or scouting is overridden, so it listens nowhere
else. A *security file* is a zenoh JSON5 config holding the ``transport/auth`` (user/password
dictionary) or ``transport/link/tls`` (mTLS) keys and an ``access_control`` section (see
``deploy/zenoh/``). Listening off loopback without one is refused: off loopback, commands
must be authenticated and authorised.

The daemon's session also gets the connection limits of :data:`ACCEPT_LIMITS` wherever the
security file leaves zenoh's own defaults (the shipped files set the same values, with the
reasons, in ``deploy/zenoh/daemon.json5``).
"""

from __future__ import annotations

import ipaddress
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

# transport/unicast key -> (zenoh 1.10's default, the daemon's value). accept_timeout (ms) and
# accept_pending bound how long and how many idle, never-handshaking TCP connections can keep
# new sessions out; max_sessions / max_links bound what open sessions cost the daemon.
ACCEPT_LIMITS: dict[str, tuple[int, int]] = {
    "accept_timeout": (10000, 2000),
    "accept_pending": (100, 100),
    "max_sessions": (1000, 32),
    "max_links": (1, 1),
}

UNAUTHENTICATED_NOTICE = (
    "microrig run: no [telemetry] security_file: commands are unauthenticated for local users "
    "(any local account can send goals and e-stops; see deploy/microrig.toml)"
)


class TelemetryConfigError(ValueError):
    """A zenoh endpoint or security file that cannot be used (the message names which)."""


@dataclass(frozen=True)
class Endpoint:
    protocol: str
    host: str
    port: int

    @property
    def is_loopback(self) -> bool:
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


def parse_endpoint(text: str) -> Endpoint:
    """``<proto>/<host>:<port>`` (IPv6 hosts in brackets); zenoh metadata after ``?``/``#``
    is ignored here. Raises :class:`TelemetryConfigError`."""
    if not isinstance(text, str):
        raise TelemetryConfigError(f"endpoint: expected a string such as {DEFAULT_ENDPOINT!r}, got {text!r}")
    core = text.split("?", 1)[0].split("#", 1)[0]
    proto, sep, address = core.partition("/")
    host, colon, port = address.rpartition(":")
    if not sep or not colon or proto not in ("tcp", "tls", "udp", "quic") or not host:
        raise TelemetryConfigError(f"endpoint {text!r}: expected <tcp|tls|udp|quic>/<host>:<port>, "
                                   f"e.g. {DEFAULT_ENDPOINT!r}")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number <= 65535:
        raise TelemetryConfigError(f"endpoint {text!r}: port {port!r} is not 0-65535")
    return Endpoint(proto, host, number)


def _load(path: Path) -> zenoh.Config:
    if not path.is_file():
        raise TelemetryConfigError(f"zenoh security file {path}: no such file")
    try:
        return zenoh.Config.from_file(str(path))
    except Exception as err:  # zenoh raises ZError with the JSON5 parser's message
        raise TelemetryConfigError(f"zenoh security file {path}: {err}") from err


def _get(conf: zenoh.Config, key: str) -> Any:
    try:
        return json.loads(conf.get_json(key))
    except Exception:
        return None


def is_secured(conf: zenoh.Config) -> bool:
    """True when ``conf`` authenticates peers (usrpwd dictionary or mTLS) and enforces an
    access-control list whose default is deny."""
    acl = _get(conf, "access_control") or {}
    authenticated = bool(_get(conf, "transport/auth/usrpwd/dictionary_file")) or bool(
        _get(conf, "transport/link/tls/enable_mtls")
    )
    return authenticated and acl.get("enabled") is True and acl.get("default_permission") == "deny"


def daemon_config(listen: Sequence[str], security_file: Path | None = None) -> zenoh.Config:
    """The daemon's session config: a peer listening on ``listen`` only."""
    endpoints = [parse_endpoint(e) for e in listen]
    if not endpoints:
        raise TelemetryConfigError("listen: at least one endpoint is needed")
    conf = _load(security_file) if security_file is not None else zenoh.Config()
    exposed = [text for text, e in zip(listen, endpoints, strict=True) if not e.is_loopback]
    if exposed and not (security_file is not None and is_secured(conf)):
        raise TelemetryConfigError(
            f"listen {', '.join(exposed)}: off loopback the daemon needs a zenoh security file with "
            "user/password or mTLS authentication and an access_control list (default deny); "
            "see deploy/zenoh/"
        )
    _apply_accept_limits(conf)
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def _apply_accept_limits(conf: zenoh.Config) -> None:
    """Our limits where ``conf`` still has zenoh's default (a file's own values are kept)."""
    for key, (zenoh_default, ours) in ACCEPT_LIMITS.items():
        if _get(conf, f"transport/unicast/{key}") == zenoh_default:
            conf.insert_json5(f"transport/unicast/{key}", json.dumps(ours))


def unauthenticated_notice(security_file: Path | None, telemetry_on: bool = True) -> str | None:
    """The line ``microrig run`` prints once at start when commands need no authentication
    (telemetry on, no security file: loopback only, but open to every local account), else
    ``None``."""
    if not telemetry_on or security_file is not None:
        return None
    return UNAUTHENTICATED_NOTICE


def print_unauthenticated_notice(security_file: Path | None, telemetry_on: bool = True,
                                 stream: TextIO | None = None) -> bool:
    """Print :func:`unauthenticated_notice`'s line to ``stream`` (stderr) if it applies; called
    once, at the start of ``microrig run``. True when printed."""
    line = unauthenticated_notice(security_file, telemetry_on)
    if line is not None:
        print(line, file=sys.stderr if stream is None else stream, flush=True)
    return line is not None


def client_config(
    connect: str,
    user: str | None = None,
    password: str | None = None,
    security_file: Path | None = None,
) -> zenoh.Config:
    """A client session to the daemon at ``connect``; ``user``/``password`` for usrpwd auth,
    ``security_file`` for anything else (e.g. TLS certificates)."""
    parse_endpoint(connect)
    if (user is None) != (password is None):
        raise TelemetryConfigError("credentials: give both a user and a password, or neither")
    conf = _load(security_file) if security_file is not None else zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return conf
