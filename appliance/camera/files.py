"""Recorded input: a video file, or a folder of images in name order (as fast as possible or paced)."""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from ..errors import SourceError
from .frames import Frame, pace

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}


class VideoFileSource:
    """A video file decoded with OpenCV."""

    def __init__(self, path: str | os.PathLike, paced: bool = False):
        self.path = Path(path)
        self.paced = paced
        self.skipped = 0
        if not self.path.exists():
            raise SourceError(f"video {self.path}: no such file")
        if self.path.stat().st_size == 0:
            raise SourceError(f"video {self.path}: the file is empty")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise SourceError(f"video {self.path}: cannot be opened as a video (unreadable, truncated or not a video)")
        self.fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
        if not (1.0 <= self.fps <= 1000.0):
            self.fps = 30.0
        self.frame_count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        ok, first = cap.read()
        if not ok or first is None:
            cap.release()
            raise SourceError(f"video {self.path}: no frame could be decoded (truncated or corrupt)")
        self.size = (first.shape[1], first.shape[0])
        self._cap: cv2.VideoCapture | None = cap
        self._first: np.ndarray | None = first

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = self._first = None

    def __iter__(self) -> Iterator[Frame]:
        cap: cv2.VideoCapture | None = self._cap
        frame: np.ndarray | None = self._first
        if cap is None:
            cap = cv2.VideoCapture(str(self.path))
            ok, frame = cap.read()
            if not ok:
                raise SourceError(f"video {self.path}: no frame could be decoded")
        self._cap = self._first = None
        index, start = 0, time.monotonic()
        try:
            while frame is not None:
                ts = index / self.fps
                if self.paced:
                    pace(start, ts)
                yield Frame(index, ts, frame)
                index += 1
                ok, frame = cap.read()
                if not ok:
                    frame = None
        finally:
            cap.release()
        if self.frame_count and index < self.frame_count - 1:
            log.warning("video %s ended after %d of %d frames (truncated?)", self.path, index, self.frame_count)


class ImageFolderSource:
    """A folder of images in name order; unreadable or odd-sized images are skipped and counted."""

    def __init__(self, path: str | os.PathLike, fps: float = 30.0, paced: bool = False):
        self.path = Path(path)
        self.fps = fps
        self.paced = paced
        self.skipped = 0
        self.files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise SourceError(f"image folder {self.path}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        self.frame_count = len(self.files)
        first = self._read(self.files[0])
        self.size = (first.shape[1], first.shape[0]) if first is not None else None

    def close(self) -> None:
        pass  # nothing held open between frames

    @staticmethod
    def _read(path: Path):
        return cv2.imread(str(path), cv2.IMREAD_COLOR)

    def __iter__(self) -> Iterator[Frame]:
        start = time.monotonic()
        decoded = 0
        for index, f in enumerate(self.files):
            img = self._read(f)
            if img is None or (self.size and (img.shape[1], img.shape[0]) != self.size):
                self.skipped += 1
                log.warning(
                    "image %s skipped: %s", f, "cannot be decoded" if img is None else f"size {img.shape[1]}x{img.shape[0]} differs"
                )
                continue
            if self.size is None:
                self.size = (img.shape[1], img.shape[0])
            ts = index / self.fps
            if self.paced:
                pace(start, ts)
            decoded += 1
            yield Frame(index, ts, img)
        if decoded == 0:
            raise SourceError(f"image folder {self.path}: none of {len(self.files)} images could be decoded")
