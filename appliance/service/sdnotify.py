"""systemd's notify protocol (sd_notify) over the datagram socket in $NOTIFY_SOCKET, standard library only."""

from __future__ import annotations

import os
import socket
import time


class Notifier:
    """READY=1, WATCHDOG=1, STATUS=..., STOPPING=1 to systemd; does nothing when not run by systemd."""

    def __init__(self, environ: dict | None = None):
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        if addr.startswith("@"):  # abstract namespace
            addr = "\0" + addr[1:]
        self.address = addr or None
        usec = env.get("WATCHDOG_USEC", "")
        # Ping at a third of the watchdog interval: two lost pings are still in time.
        self.watchdog_interval = int(usec) / 1e6 / 3 if usec.isdigit() and int(usec) > 0 else None
        self._last_ping = 0.0
        self._sock = None
        if self.address:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, message: str) -> bool:
        if not self._sock or not self.address:
            return False
        try:
            self._sock.sendto(message.encode(), self.address)
            return True
        except OSError:
            return False

    def status(self, status: str) -> None:
        self.notify(f"STATUS={status}")

    def ready(self, status: str = "") -> None:
        self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def watchdog(self) -> None:
        """A watchdog ping, at most once per third of WatchdogSec (or once a second without one)."""
        now = time.monotonic()
        if now - self._last_ping >= (self.watchdog_interval or 1.0):
            self._last_ping = now
            self.notify("WATCHDOG=1")

    def stopping(self) -> None:
        self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock:
            self._sock.close()
            self._sock = None
