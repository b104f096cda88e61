"""The MQTT tests' broker: appliance.devkit's Mosquitto, installed by ``tools/install_mosquitto.sh`` where it is
missing; where that fails the tests skip with the reason, except under CI, where they fail. And a test CA.

The subscriber is appliance.devkit's ``Subscriber``.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from conftest import unavailable

from appliance.devkit import broker as devkit
from appliance.devkit.process import HarnessError


class Broker(devkit.Broker):
    """One mosquitto process (installed where missing); ``restart`` brings it back on the same port (its state is not
    persisted). A broker that cannot be had skips the test (under CI: fails it)."""

    def __init__(self, folder: Path, *, passwords: dict[str, str] | None = None, tls: dict[str, Path] | None = None):
        try:
            super().__init__(folder, passwords=passwords, tls=tls, install=True)
        except HarnessError as exc:
            unavailable("the MQTT broker", str(exc))

    def start(self) -> Broker:
        try:
            super().start()
        except HarnessError as exc:
            unavailable("the MQTT broker", str(exc))
        return self


def make_test_ca(folder: Path) -> dict[str, Path]:
    """A CA and a server certificate for 127.0.0.1 (openssl), for the TLS test."""
    if shutil.which("openssl") is None:
        unavailable("openssl", "no openssl to make a test CA")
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
