"""Which sockets a process listens on, from ``/proc`` (Linux): for tests and ``status`` checks
that the daemon listens only where it was told."""

from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

_TCP_LISTEN = "0A"


@dataclass(frozen=True)
class BoundSocket:
    protocol: str  # "tcp" | "udp"
    host: str
    port: int


def _socket_inodes(pid: int) -> set[str]:
    inodes = set()
    fd_dir = Path(f"/proc/{pid}/fd")
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue  # closed while we looked
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return inodes


def _address(hex_addr: str) -> tuple[str, int]:
    host_hex, port_hex = hex_addr.split(":")
    raw = bytes.fromhex(host_hex)
    # /proc prints each 32-bit word in host (little-endian) order.
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
    return str(ipaddress.ip_address(words)), int(port_hex, 16)


def bound_sockets(pid: int) -> set[BoundSocket]:
    """TCP sockets in LISTEN state and every bound UDP socket owned by ``pid``."""
    inodes = _socket_inodes(pid)
    found = set()
    for protocol, files in (("tcp", ("tcp", "tcp6")), ("udp", ("udp", "udp6"))):
        for name in files:
            path = Path(f"/proc/{pid}/net/{name}")
            if not path.exists():
                continue
            for line in path.read_text().splitlines()[1:]:
                fields = line.split()
                local, state, inode = fields[1], fields[3], fields[9]
                if inode not in inodes or (protocol == "tcp" and state != _TCP_LISTEN):
                    continue
                host, port = _address(local)
                found.add(BoundSocket(protocol, host, port))
    return found
