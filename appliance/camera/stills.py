"""Frames for the command line's stitch and calibrate: one image, or frames taken evenly from a video or a folder."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import SourceError
from .checks import check_image_file
from .files import IMAGE_SUFFIXES, ImageFolderSource, VideoFileSource


def is_image_path(path: str | Path) -> bool:
    return Path(path).suffix.lower() in IMAGE_SUFFIXES


def read_image(path: str | Path) -> np.ndarray:
    """(H, W, 3) BGR image at ``path``; SourceError if it is missing, empty, a cut JPEG or not an image."""
    p = Path(path)
    if not p.is_file():
        raise SourceError(f"image {p}: no such file")
    check_image_file(p)
    img = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if img is None:
        raise SourceError(f"image {p}: cannot be decoded")
    return img


def sample_frames(path: str | Path, count: int) -> list[np.ndarray]:
    """``count`` frames spread evenly over a video or an image folder (all of them if there are fewer); one image: itself."""
    p = Path(path)
    if p.is_file() and is_image_path(p):
        return [read_image(p)]
    if p.is_dir():
        folder = ImageFolderSource(p)
        picks = np.unique(np.linspace(0, len(folder.files) - 1, min(count, len(folder.files))).round().astype(int))
        return [read_image(folder.files[k]) for k in picks]
    video = VideoFileSource(p)  # SourceError for a missing or unreadable file
    n = video.frame_count
    video.close()
    cap = cv2.VideoCapture(str(p))
    frames = []
    try:
        for k in range(count):
            if n > count:
                cap.set(cv2.CAP_PROP_POS_FRAMES, int(k * n / count))
            ok, f = cap.read()
            if not ok:
                break
            frames.append(f)
    finally:
        cap.release()
    if not frames:
        raise SourceError(f"video {p}: no frame could be decoded")
    return frames
