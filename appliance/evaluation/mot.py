"""MOTChallenge text files, read and written in one place: rows ``frame,id,x,y,w,h,conf,-1,-1,-1``, frames from 1."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TextIO

import numpy as np

from ..errors import ApplianceError


class EvalInputError(ApplianceError):
    """A malformed MOTChallenge file; the message names the file and the line."""


def format_row(frame: int, track_id: int, box, conf: float) -> str:
    x, y, w, h = (float(v) for v in box)
    return f"{frame},{track_id},{x:.2f},{y:.2f},{w:.2f},{h:.2f},{conf:.4f},-1,-1,-1\n"


def write_detections(out: TextIO, frame: int, boxes: np.ndarray, scores: np.ndarray) -> None:
    """Detection rows (id -1) for one frame; ``frame`` counts from 1."""
    for box, score in zip(boxes, scores):
        out.write(format_row(frame, -1, box, score))


def load_mot(path: str | Path, is_gt: bool) -> np.ndarray:
    """(K, 7) rows frame, id, x, y, w, h, conf of a MOTChallenge file.

    Each line needs at least six numbers; frame >= 1, id >= 0 (detections' -1
    is refused), w and h > 0. In ground truth, a row whose 7th column is 0 is
    an ignored box (MOTChallenge's convention) and is dropped.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise EvalInputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(" ", "").split(",")
        if len(parts) < 6:
            raise EvalInputError(f"{path}:{lineno}: expected at least 6 comma-separated values, got {len(parts)}: {line!r}")
        try:
            vals = [float(v) for v in parts[:7]]
        except ValueError:
            raise EvalInputError(f"{path}:{lineno}: not a number in {line!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise EvalInputError(f"{path}:{lineno}: not a finite number in {line!r}")
        frame, tid, x, y, w, h = vals[:6]
        conf = vals[6] if len(vals) > 6 else 1.0
        if frame < 1 or frame != int(frame):
            raise EvalInputError(f"{path}:{lineno}: frame must be a whole number from 1, got {parts[0]}")
        if tid < 0 or tid != int(tid):
            raise EvalInputError(f"{path}:{lineno}: id must be a whole number >= 0, got {parts[1]}")
        if w <= 0 or h <= 0:
            raise EvalInputError(f"{path}:{lineno}: width and height must be positive, got {parts[4]} x {parts[5]}")
        if is_gt and len(vals) > 6 and conf == 0:
            continue
        rows.append((frame, tid, x, y, w, h, conf))
    arr = np.array(rows, dtype=np.float64).reshape(-1, 7)
    frames_ids = arr[:, :2].astype(np.int64)
    if len(np.unique(frames_ids, axis=0)) != len(arr):
        dup = _first_duplicate(text, frames_ids)
        raise EvalInputError(f"{path}:{dup}: the same id appears twice in one frame")
    return arr


def _first_duplicate(text: str, frames_ids: np.ndarray) -> int:
    seen = set()
    for lineno, line in enumerate(text.splitlines(), start=1):
        parts = line.strip().split(",")
        if len(parts) < 2 or not line.strip() or line.startswith("#"):
            continue
        key = (parts[0].strip(), parts[1].strip())
        if key in seen:
            return lineno
        seen.add(key)
    return 0
