"""The package as a user installs it: ``pip install .`` (not editable) into a fresh venv, used from another directory.

Profiles and the dashboard must come from the installed package data, not from
the checkout. Installing needs the package registry (or pip's cache); where it
cannot be reached the test skips with the reason, except under CI.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from appliance.devkit import free_port

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    venv = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", str(ROOT)], capture_output=True, text=True, timeout=600
    )
    if pip.returncode != 0:
        msg = f"pip install . failed (no registry?): {pip.stderr.strip()[-400:]}"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return venv / "bin" / "appliance"


def _clean_env(tmp_path: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("APPLIANCE_") and k != "PYTHONPATH"}
    env["APPLIANCE_SHARED"] = str(tmp_path / "no-shared")  # nothing of the checkout's surroundings
    return env


def test_installed_package_stitches_with_a_shipped_profile(installed, tmp_path):
    dual = tmp_path / "dual.png"
    rng = np.random.default_rng(0)
    cv2.imwrite(str(dual), rng.integers(0, 255, (360, 640, 3), dtype=np.uint8))  # 16:9, the Theta S live stream
    work = tmp_path / "elsewhere"
    work.mkdir()
    run = subprocess.run(
        [str(installed), "stitch", "--input", str(tmp_path), "--profile", "theta-s", "--output", "out.mp4"],
        cwd=work,
        env=_clean_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    assert "profile theta-s" in run.stdout and (work / "out.mp4").stat().st_size > 0


def test_installed_package_serves_the_api_and_dashboard(installed, tmp_path):
    port = free_port()
    proc = subprocess.Popen(
        [str(installed), "serve", "--source", "synthetic", "--port", str(port)],
        cwd=tmp_path,
        env=_clean_env(tmp_path),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        health, page = None, b""
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                health = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2))
                page = urllib.request.urlopen(f"http://127.0.0.1:{port}/static/app.js", timeout=2).read()
                if health.get("ready"):
                    break
            except OSError:
                time.sleep(0.3)
        assert health is not None and health["ready"], proc.stderr.read() if proc.poll() is not None else "not ready in 60 s"
        assert health["embedded_default_source"] and b"WebSocket" in page
    finally:
        proc.terminate()
        proc.wait(10)
