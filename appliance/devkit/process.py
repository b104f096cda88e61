"""Processes the harness starts: waiting on a condition, stopping one, its CPU seconds, and the harness's own error."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable


class HarnessError(SystemExit):
    """What the harness needs is missing or did not come up (mosquitto, the daemon, a client): a SystemExit with the
    reason, so that a tool ends with it as a message; the tests turn it into a skip or a failure (tests/mqtt_helpers.py)."""


def wait_until(predicate: Callable[[], object], timeout: float = 10.0, step: float = 0.1) -> bool:
    """``predicate()`` every ``step`` seconds until it is true or ``timeout`` has passed; whether it became true
    (asked once more at the end)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step)
    return bool(predicate())


def stop_process(proc: subprocess.Popen, timeout: float = 10.0) -> bool:
    """SIGTERM, then SIGKILL if it has not exited within ``timeout`` seconds; True when SIGTERM was enough."""
    if proc.poll() is not None:
        return True
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout)
        return True
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)
        return False


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process (all its threads) from /proc/PID/stat; 0.0 once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
