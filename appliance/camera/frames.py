"""What every frame source yields, and what the service needs of a source.

A source is iterated for ``Frame`` objects (index from 0, timestamp, BGR image).
Unreadable input is a SourceError naming the path; a frame that cannot be
decoded is skipped and counted in ``skipped``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np


def pace(start: float, media_time: float) -> None:
    """Sleep until ``media_time`` seconds after the monotonic ``start``: deliver a file as a camera would."""
    delay = start + media_time - time.monotonic()
    if delay > 0:
        time.sleep(delay)


@dataclass
class Frame:
    index: int  # 0-based position in the source
    timestamp: float  # seconds: media time for files and recordings; the wall clock for V4L2 and MJPEG, an arrival clock for streams
    image: np.ndarray  # (H, W, 3) uint8 BGR


class FrameSource(Protocol):
    """A camera, a file or a generated scene: what the capture thread, the CLI and /stats rely on."""

    @property
    def fps(self) -> float:
        """Nominal frames per second (0 when the source does not say)."""

    @property
    def skipped(self) -> int:
        """Frames that could not be decoded and were left out."""

    @property
    def path(self) -> str | os.PathLike[str]:
        """What it reads from: a path, a device, a URL or "synthetic"."""

    def __iter__(self) -> Iterator[Frame]: ...

    def close(self) -> None: ...
