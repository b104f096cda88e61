"""Shared fixtures: where the real models and footage are, and small helpers.

Tests that need ../shared (models, the meeting clip, the reference tables)
skip with a reason when it is absent, except under CI (CI=true), where its
absence is a failure.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NoReturn

import pytest

from appliance.resources import shared_dir


def unavailable(what: str, reason: str) -> NoReturn:
    """A skip with ``reason`` where ``what`` (the shared material, a program) is missing; under CI (CI=true) a failure."""
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"under CI {what} must be available: {reason}")
    pytest.skip(reason)


def need_shared(relative: str) -> Path:
    path = shared_dir() / relative
    if not path.exists():
        unavailable("the shared material", f"{path} is absent (set APPLIANCE_SHARED to the shared folder)")
    return path


@pytest.fixture
def yolox_path() -> Path:
    return need_shared("models/yolox_nano_416.onnx")


@pytest.fixture
def meeting_clip() -> Path:
    return need_shared("media/app360_meeting.mp4")


@pytest.fixture(scope="session")
def meeting_frames():
    """A few frames of the meeting clip (every 40th), or a skip."""
    import cv2

    path = need_shared("media/app360_meeting.mp4")
    cap = cv2.VideoCapture(str(path))
    frames = []
    i = 0
    while True:
        ok, f = cap.read()
        if not ok:
            break
        if i % 40 == 0:
            frames.append(f)
        i += 1
    cap.release()
    return frames
