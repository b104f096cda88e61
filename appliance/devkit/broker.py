"""A real Mosquitto on a free loopback port, and a real paho subscriber to it.

The broker is Debian's ``mosquitto``; ``install=True`` runs the project's ``tools/install_mosquitto.sh`` where it is
missing (what the tests do; a tool says how to install it instead). What cannot be found or started is a
HarnessError with the reason.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

from .ports import free_port
from .process import HarnessError, stop_process, wait_until
from .programs import mosquitto_binary


class Broker:
    """One mosquitto process on 127.0.0.1 and a port of its own, its config and log in ``folder``; ``stop`` and
    ``start`` (or ``restart``) bring it back on the same port.

    ``persistent``: its state kept across a restart (a subscriber's session, its subscription and the QoS 1 messages
    queued for it, up to 100000), as a fleet's broker would; else nothing is kept. ``passwords``: {user: password},
    anonymous clients refused. ``tls``: {"ca", "cert", "key"} files, the listener speaks TLS only."""

    def __init__(
        self,
        folder: Path,
        *,
        persistent: bool = False,
        passwords: dict[str, str] | None = None,
        tls: dict[str, Path] | None = None,
        install: bool = False,
    ):
        self.binary = mosquitto_binary(install)
        self.folder = folder
        self.port = free_port()
        self.tls = tls
        lines = [f"listener {self.port} 127.0.0.1"]
        if persistent:
            lines += ["persistence true", f"persistence_location {folder}/", "max_queued_messages 100000"]
        else:
            lines.append("persistence false")
        lines += ["log_dest stderr", "log_type error", "log_type warning"]
        if os.geteuid() == 0:
            lines.append("user root")  # the files here are readable by their owner only
        if passwords:
            pwfile = folder / "passwd"
            pwfile.write_text("")
            for user, password in passwords.items():
                subprocess.run(["mosquitto_passwd", "-b", str(pwfile), user, password], check=True, capture_output=True)
            lines += ["allow_anonymous false", f"password_file {pwfile}"]
        else:
            lines.append("allow_anonymous true")
        if tls:
            lines += [f"cafile {tls['ca']}", f"certfile {tls['cert']}", f"keyfile {tls['key']}"]
        self.conf = folder / "mosquitto.conf"
        self.conf.write_text("\n".join(lines) + "\n")
        self.log = folder / "mosquitto.log"
        self.proc: subprocess.Popen | None = None

    def start(self) -> Broker:
        """Starts it and returns once it accepts connections (within 10 s)."""
        with self.log.open("ab") as err:
            self.proc = subprocess.Popen([self.binary, "-c", str(self.conf)], stdout=subprocess.DEVNULL, stderr=err)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise HarnessError(f"mosquitto exited at start: {self.log.read_text()[-400:]}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return self
            except OSError:
                time.sleep(0.05)
        raise HarnessError("mosquitto did not listen within 10 s")

    def stop(self) -> None:
        if self.proc is not None:
            stop_process(self.proc, 10)
        self.proc = None

    def restart(self, down_s: float = 0.0) -> None:
        self.stop()
        time.sleep(down_s)
        self.start()


class Subscriber:
    """A paho client subscribed to ``topics`` at ``qos`` on the broker at 127.0.0.1:``port``; every message is kept as
    (topic, payload bytes, retain, arrival wall time). The constructor returns once the broker acknowledged the
    subscription (HarnessError after 10 s).

    ``persistent``: MQTT 3.1.1 with clean_session off and a fixed ``client_id``: what it misses while it or the broker
    is away, the broker delivers afterwards (a persistent broker keeps it across its own restart)."""

    def __init__(
        self,
        port: int,
        topics: str | list[str],
        *,
        qos: int = 1,
        client_id: str = "",
        tls_ca: Path | None = None,
        persistent: bool = False,
    ):
        import paho.mqtt.client as paho
        from paho.mqtt.enums import CallbackAPIVersion, MQTTProtocolVersion

        self.messages: list[tuple[str, bytes, bool, float]] = []
        self.connects = 0
        self.topics = [topics] if isinstance(topics, str) else list(topics)
        self.qos = qos
        self._lock = threading.Lock()
        self._subscribed = threading.Event()
        client_id = client_id or (f"sub-{os.getpid()}" if persistent else f"sub-{time.monotonic_ns()}")
        extra = {"clean_session": False, "protocol": MQTTProtocolVersion.MQTTv311} if persistent else {}
        self.client = paho.Client(CallbackAPIVersion.VERSION2, client_id=client_id, **extra)  # type: ignore[arg-type]
        if tls_ca is not None:
            self.client.tls_set(ca_certs=str(tls_ca))
        self.client.on_connect = self._on_connect
        self.client.on_subscribe = lambda *a: self._subscribed.set()
        self.client.on_message = self._on_message
        self.client.reconnect_delay_set(1, 2 if persistent else 1)
        self.client.connect("127.0.0.1", port, keepalive=10)
        self.client.loop_start()
        if not self._subscribed.wait(10):
            self.close()
            raise HarnessError("the MQTT subscriber could not subscribe")

    def _on_connect(self, client, userdata, flags, reason, properties) -> None:
        self.connects += 1
        client.subscribe([(t, self.qos) for t in self.topics])

    def _on_message(self, client, userdata, msg) -> None:
        with self._lock:
            self.messages.append((msg.topic, bytes(msg.payload), bool(msg.retain), time.time()))

    def on(self, suffix: str = "") -> list[tuple[str, bytes, bool, float]]:
        """The messages so far of the topics that end with ``suffix`` (all of them by default)."""
        with self._lock:
            return [m for m in self.messages if m[0].endswith(suffix)]

    def json_on(self, suffix: str = "") -> list[dict]:
        return [json.loads(m[1]) for m in self.on(suffix)]

    def events(self, suffix: str = "") -> list[tuple[dict, float]]:
        """(payload as JSON, arrival wall time) of each message; one that is not JSON as {"unparsable": its start}."""
        out = []
        for _, payload, _, when in self.on(suffix):
            try:
                body = json.loads(payload)
            except ValueError:
                body = {"unparsable": payload[:80].decode(errors="replace")}
            out.append((body, when))
        return out

    def clear(self) -> None:
        with self._lock:
            self.messages.clear()

    def wait_for(self, suffix: str, predicate: Callable[[list], object] = bool, timeout: float = 10.0) -> list:
        """The messages on *``suffix`` once ``predicate`` holds for them (AssertionError after ``timeout``)."""
        found: list = []

        def holds() -> bool:
            found[:] = self.on(suffix)
            return bool(predicate(found))

        if wait_until(holds, timeout, 0.02):
            return found
        raise AssertionError(f"no matching message on *{suffix} within {timeout} s; got {[m[0] for m in self.messages][-10:]}")

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()
