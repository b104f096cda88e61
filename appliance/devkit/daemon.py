"""`appliance serve` of this checkout as a subprocess on loopback: its command line, its config file, and ``Daemon``,
which starts it, waits until /health says ready, stops it and reports its CPU seconds."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from appliance.resources import PROJECT_ROOT as ROOT

from .api import http_get_json
from .ports import free_port
from .process import HarnessError, cpu_seconds, stop_process


def serve_command(source: str | None, port: int, config: Path | None = None, log_level: str = "WARNING") -> list[str]:
    """The command line of `appliance serve` of this checkout on ``port`` (the venv's entry point, else this Python)."""
    exe = ROOT / ".venv" / "bin" / "appliance"
    return [
        str(exe) if exe.exists() else sys.executable,
        *([] if exe.exists() else ["-m", "appliance.cli"]),
        "--log-level",
        log_level,
        "serve",
        *(["--source", source] if source else []),
        *(["--config", str(config)] if config else []),
        "--port",
        str(port),
    ]


def daemon_env(extra: dict | None = None) -> dict:
    """This process's environment with the checkout first on PYTHONPATH (whichever venv runs it), and ``extra``."""
    return {**os.environ, "PYTHONPATH": str(ROOT), **(extra or {})}


def health_ready(port: int) -> bool:
    """Whether the daemon on ``port`` answers /health with ready (False while nothing answers)."""
    try:
        return bool(http_get_json(port, "/health").get("ready"))
    except (OSError, ValueError):
        return False


def write_toml(path: Path, sections: dict[str, dict]) -> Path:
    """A config file of plain values (str, bool, int, float), one table per section."""

    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        return json.dumps(str(v))

    text = "".join(f"[{name}]\n" + "".join(f"{k} = {value(v)}\n" for k, v in keys.items()) for name, keys in sections.items() if keys)
    path.write_text(text)
    return path


class Daemon:
    """`appliance serve` on 127.0.0.1:``port`` (default: a free one) with ``source`` and ``config``; ``start`` returns
    once /health says ready (HarnessError if it exits first or is not ready within ``ready_s``), ``stop`` sends SIGTERM
    (SIGKILL after ``stop_s``). As a context manager it is started on entry and stopped on exit, whatever happened.

    ``log``: its stderr is appended to that file (for long runs: a pipe nobody reads would fill and block its
    logging); without one it is a pipe, read back when it exits at start. ``env``: more environment variables;
    ``preexec_fn``: run in the child before it starts (a resource limit)."""

    def __init__(
        self,
        source: str | None = None,
        *,
        config: Path | None = None,
        port: int | None = None,
        env: dict | None = None,
        log: Path | None = None,
        log_level: str = "WARNING",
        ready_s: float = 120.0,
        stop_s: float = 10.0,
        preexec_fn: Callable[[], object] | None = None,
    ):
        self.source, self.config, self.log = source, config, log
        self.port = port if port is not None else free_port()
        self.env, self.log_level, self.ready_s, self.stop_s, self.preexec_fn = env, log_level, ready_s, stop_s, preexec_fn
        self.proc: subprocess.Popen | None = None
        self.cpu_s: float | None = None  # its CPU seconds when it was stopped

    @property
    def command(self) -> list[str]:
        return serve_command(self.source, self.port, self.config, self.log_level)

    @property
    def pid(self) -> int:
        assert self.proc is not None, "the daemon is not started"
        return self.proc.pid

    def start(self) -> Daemon:
        stderr = self.log.open("ab") if self.log is not None else subprocess.PIPE
        proc = self.proc = subprocess.Popen(
            self.command,
            env=daemon_env(self.env),
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=stderr,
            preexec_fn=self.preexec_fn,
        )
        if self.log is not None:
            stderr.close()  # type: ignore[union-attr]  # the child has its own copy
        deadline = time.monotonic() + self.ready_s
        while time.monotonic() < deadline:
            if health_ready(self.port):
                return self
            if proc.poll() is not None:
                said = self.log.read_text()[-2000:] if self.log is not None else proc.stderr.read().decode()  # type: ignore[union-attr]
                raise HarnessError(f"server exited: {said}")
            time.sleep(0.5)
        proc.kill()
        proc.wait(10)
        raise HarnessError(f"server did not become ready in {self.ready_s:.0f} s")

    def stop(self) -> bool:
        """Stops it (a second call does nothing); True when SIGTERM was enough. Its CPU seconds are kept in ``cpu_s``."""
        if self.proc is None:
            return True
        if self.proc.poll() is None:
            self.cpu_s = cpu_seconds(self.proc.pid)
        return stop_process(self.proc, self.stop_s)

    def cpu_seconds(self) -> float:
        """Its user + system CPU seconds so far (all its threads)."""
        return cpu_seconds(self.pid) if self.proc is not None and self.proc.poll() is None else (self.cpu_s or 0.0)

    def get(self, path: str) -> dict:
        """GET ``path`` of it as JSON."""
        return http_get_json(self.port, path)

    def stats(self) -> dict:
        return self.get("/stats")

    def __enter__(self) -> Daemon:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
