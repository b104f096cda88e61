"""A real Mosquitto broker on a free loopback port, and a real subscriber, for the MQTT tests.

The broker is Debian's ``mosquitto``, installed by ``tools/install_mosquitto.sh`` where it is
missing; where that fails the tests skip with the reason, except under CI, where they fail.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import paho.mqtt.client as paho
import pytest
from paho.mqtt.enums import CallbackAPIVersion

ROOT = Path(__file__).resolve().parent.parent


def _not_available(reason: str) -> None:
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"under CI the MQTT broker must be available: {reason}")
    pytest.skip(reason)


def mosquitto_binary() -> str:
    found = shutil.which("mosquitto") or ("/usr/sbin/mosquitto" if os.path.exists("/usr/sbin/mosquitto") else None)
    if found is None:
        r = subprocess.run(["bash", str(ROOT / "tools" / "install_mosquitto.sh")], capture_output=True, text=True, timeout=900)
        found = shutil.which("mosquitto") or ("/usr/sbin/mosquitto" if os.path.exists("/usr/sbin/mosquitto") else None)
        if r.returncode != 0 or found is None:
            _not_available(f"no MQTT broker: mosquitto could not be installed ({r.stderr.strip()[-300:]})")
    assert found is not None
    return found


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Broker:
    """One mosquitto process; ``restart`` brings it back on the same port (its state is not persisted)."""

    def __init__(self, folder: Path, *, passwords: dict[str, str] | None = None, tls: dict[str, Path] | None = None):
        self.binary = mosquitto_binary()
        self.folder = folder
        self.port = free_port()
        self.tls = tls
        lines = [f"listener {self.port} 127.0.0.1", "persistence false", "log_dest stderr", "log_type error", "log_type warning"]
        if os.geteuid() == 0:
            lines.append("user root")  # the test's files are readable by their owner only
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
        self.proc = subprocess.Popen([self.binary, "-c", str(self.conf)], stdout=subprocess.DEVNULL, stderr=self.log.open("ab"))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                _not_available(f"mosquitto exited at start: {self.log.read_text()[-400:]}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return self
            except OSError:
                time.sleep(0.05)
        _not_available("mosquitto did not listen within 10 s")
        return self

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(10)
        self.proc = None

    def restart(self, down_s: float = 0.0) -> None:
        self.stop()
        time.sleep(down_s)
        self.start()


class Subscriber:
    """A real paho client subscribed to ``topics``; messages are kept as (topic, payload bytes, retain)."""

    def __init__(self, port: int, topics: list[str], *, qos: int = 1, client_id: str = "", tls_ca: Path | None = None):
        self.messages: list[tuple[str, bytes, bool, float]] = []
        self._lock = threading.Lock()
        self._subscribed = threading.Event()
        self.topics = topics
        self.qos = qos
        self.client = paho.Client(CallbackAPIVersion.VERSION2, client_id=client_id or f"sub-{time.monotonic_ns()}")
        if tls_ca is not None:
            self.client.tls_set(ca_certs=str(tls_ca))
        self.client.on_connect = self._on_connect
        self.client.on_subscribe = lambda *a: self._subscribed.set()
        self.client.on_message = self._on_message
        self.client.reconnect_delay_set(1, 1)
        self.client.connect("127.0.0.1", port, keepalive=10)
        self.client.loop_start()
        assert self._subscribed.wait(10), "the subscriber could not subscribe"

    def _on_connect(self, client, userdata, flags, reason, properties) -> None:
        client.subscribe([(t, self.qos) for t in self.topics])

    def _on_message(self, client, userdata, msg) -> None:
        with self._lock:
            self.messages.append((msg.topic, bytes(msg.payload), bool(msg.retain), time.time()))

    def on(self, suffix: str) -> list[tuple[str, bytes, bool, float]]:
        with self._lock:
            return [m for m in self.messages if m[0].endswith(suffix)]

    def json_on(self, suffix: str) -> list[dict]:
        return [json.loads(m[1]) for m in self.on(suffix)]

    def wait_for(self, suffix: str, predicate=lambda msgs: bool(msgs), timeout: float = 10.0) -> list:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msgs = self.on(suffix)
            if predicate(msgs):
                return msgs
            time.sleep(0.02)
        raise AssertionError(f"no matching message on *{suffix} within {timeout} s; got {[m[0] for m in self.messages][-10:]}")

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


def make_test_ca(folder: Path) -> dict[str, Path]:
    """A CA and a server certificate for 127.0.0.1 (openssl), for the TLS test."""
    if shutil.which("openssl") is None:
        _not_available("no openssl to make a test CA")
    ca_key, ca, key, csr, cert = (folder / n for n in ("ca.key", "ca.crt", "server.key", "server.csr", "server.crt"))
    ext = folder / "san.ext"
    ext.write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    run = lambda *args: subprocess.run(["openssl", *args], check=True, capture_output=True)  # noqa: E731
    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(ca_key), "-out", str(ca), "-days", "2", "-subj", "/CN=test CA")
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(csr), "-subj", "/CN=127.0.0.1")
    run(
        "x509",
        "-req",
        "-in",
        str(csr),
        "-CA",
        str(ca),
        "-CAkey",
        str(ca_key),
        "-CAcreateserial",
        "-out",
        str(cert),
        "-days",
        "2",
        "-extfile",
        str(ext),
    )
    return {"ca": ca, "cert": cert, "key": key}
