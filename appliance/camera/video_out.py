"""A video file written frame by frame (the command line's track, view and stitch outputs)."""

from __future__ import annotations

import os
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np

from ..errors import SourceError

#: what the frames are encoded with: MPEG-4 part 2, which every OpenCV build writes
FOURCC = "mp4v"
DEFAULT_FPS = 30.0


class VideoOut:
    """An mp4 written frame by frame, opened at the first frame's size; without a path, writing does nothing.

    The folder is made at the first frame, so nothing is left behind when no frame comes.
    A file that cannot be opened for writing is a :class:`~appliance.errors.SourceError`.
    """

    def __init__(self, path: str | os.PathLike[str] | None, fps: float | None = DEFAULT_FPS):
        self.path = None if path is None else Path(path)
        self.fps = fps or DEFAULT_FPS  # 0 or None: a source that does not say
        self.frames = 0
        self._writer: cv2.VideoWriter | None = None

    def write(self, img: np.ndarray) -> None:
        """Append one (H, W, 3) BGR frame; the first one fixes the video's size."""
        if self.path is None:
            return
        if self._writer is None:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise SourceError(f"cannot write video {self.path}: {exc.strerror or exc}") from None
            size = (img.shape[1], img.shape[0])
            writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter.fourcc(*FOURCC), self.fps, size)
            if not writer.isOpened():
                raise SourceError(f"cannot write video {self.path}")
            self._writer = writer
        self._writer.write(img)
        self.frames += 1

    def close(self) -> None:
        """Finish the file (nothing when no frame was written); closing twice is harmless."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None

    def __enter__(self) -> VideoOut:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
