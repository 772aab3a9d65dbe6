"""The CLI side of zenoh: connect to a daemon, send a command, follow the state.

Failures are :class:`ClientError` with one clear line: nothing listening at the endpoint,
the daemon refusing the session (bad or missing credentials), a command that nobody answered
(not authorised by the daemon's access-control list, or no daemon for that rig name), or a
timeout.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from daemon.telemetry.commands import CommandError, decode_reply
from daemon.telemetry.keys import RigKeys
from daemon.telemetry.session import TelemetryConfigError, client_config, parse_endpoint


class ClientError(Exception):
    """A one-line failure of a client command (no daemon, refused, timeout, bad reply)."""


def _probe_tcp(endpoint: str, timeout_s: float) -> None:
    """Tell "nothing listening" apart from "zenoh refused us" (zenoh says the same for both)."""
    e = parse_endpoint(endpoint)
    if e.protocol not in ("tcp", "tls"):
        return
    try:
        with socket.create_connection((e.host, e.port), timeout=timeout_s):
            pass
    except OSError as err:
        raise ClientError(f"no daemon at {endpoint}: {err.strerror or err}") from err


class RigClient:
    """A zenoh client session to one rig's daemon (context manager)."""

    def __init__(
        self,
        connect: str,
        rig: str,
        user: str | None = None,
        password: str | None = None,
        security_file: Path | None = None,
        connect_timeout_s: float = 2.0,
    ) -> None:
        try:
            self.keys = RigKeys(rig)
            config = client_config(connect, user, password, security_file)
        except (TelemetryConfigError, ValueError) as err:
            raise ClientError(str(err)) from err
        _probe_tcp(connect, connect_timeout_s)
        try:
            self.session = zenoh.open(config)
        except zenoh.ZError as err:
            if user is not None:
                hint = "wrong user/password?"
            elif security_file is not None:
                hint = "certificate or credentials in the zenoh config refused?"
            else:
                hint = "the daemon may require --user/--password or a certificate"
            raise ClientError(f"daemon at {connect} refused the session ({hint})") from err
        self.connect = connect

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> RigClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def command(
        self, name: str, body: dict[str, Any] | None = None, timeout_s: float = 5.0
    ) -> dict[str, Any]:
        """Send command ``name`` with JSON ``body``; returns the reply dict (``ok`` true or
        false). Raises :class:`ClientError` when no reply arrives."""
        key = self.keys.command(name)
        payload = b"" if body is None else json.dumps(body).encode()
        replies = self.session.get(key, payload=payload, timeout=timeout_s,
                                   target=zenoh.QueryTarget.BEST_MATCHING)
        errors: list[str] = []
        for reply in replies:
            if reply.ok is not None:
                try:
                    return decode_reply(reply.ok.payload.to_bytes())
                except CommandError as err:
                    raise ClientError(f"{key}: {err}") from err
            errors.append(reply.err.payload.to_string())
        if errors:
            raise ClientError(f"{key}: {'; '.join(errors)}")
        raise ClientError(
            f"{key}: no reply from {self.connect} within {timeout_s:g} s (not authorised to command this "
            f"rig, no daemon for rig {self.keys.rig!r}, or the daemon is busy)"
        )

    def subscribe(self, key: str, callback: Callable[[dict[str, Any]], None]) -> zenoh.Subscriber:
        """Call ``callback`` with each JSON message on ``key`` (on a zenoh thread)."""

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                body = json.loads(sample.payload.to_bytes())
            except ValueError:
                return
            if isinstance(body, dict):
                callback(body)

        return self.session.declare_subscriber(key, on_sample)
