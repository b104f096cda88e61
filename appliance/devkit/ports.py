"""Free ports on loopback: bound to port 0, the kernel's pick read back, the socket closed (free until someone takes it)."""

from __future__ import annotations

import socket


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A free TCP port on 127.0.0.1 (``kind=socket.SOCK_DGRAM``: a UDP one)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port() -> int:
    """A free UDP port on 127.0.0.1."""
    return free_port(socket.SOCK_DGRAM)
