"""The daemon's JSON endpoints read over loopback with a bare socket (no client library between the tool and the figures)."""

from __future__ import annotations

import json
import socket


def http_get_json(port: int, path: str, timeout: float = 5.0) -> dict:
    """GET ``path`` on 127.0.0.1:``port`` (HTTP/1.1, Connection: close) and its body as JSON. OSError when nothing
    answers, ValueError when the body is not JSON."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n".encode())
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    _, _, body = data.partition(b"\r\n\r\n")
    return json.loads(body)
