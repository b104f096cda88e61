"""MOTChallenge text rows: ``frame,id,x,y,w,h,conf,-1,-1,-1`` with frames from 1."""

from __future__ import annotations

from typing import TextIO

import numpy as np


def format_row(frame: int, track_id: int, box, conf: float) -> str:
    x, y, w, h = (float(v) for v in box)
    return f"{frame},{track_id},{x:.2f},{y:.2f},{w:.2f},{h:.2f},{conf:.4f},-1,-1,-1\n"


def write_detections(out: TextIO, frame: int, boxes: np.ndarray, scores: np.ndarray) -> None:
    """Detection rows (id -1) for one frame; ``frame`` counts from 1."""
    for box, score in zip(boxes, scores):
        out.write(format_row(frame, -1, box, score))
