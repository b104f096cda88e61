"""The moving-platform evaluation: the real meeting clip under a known camera rotation, tracked with and without
compensation, compared with the static run's own output rotated the same way.

For each motion profile (``appliance.evaluation.motion_profiles``) and frame rate, every frame of the
world-aligned clip is re-rendered as the moving camera sees it; a camera mounted upside down is turned
upright first, as the source chain does for ``mount.orientation = "inverted"``. The reference is what
the pipeline tracks on the static clip, each box moved to where the rotation puts it.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from .. import geometry
from ..camera.mount import INVERTED
from ..config import ApplianceConfig, with_overrides
from ..pipeline import DetectionResult, Pipeline
from ..rotation import EquirectRotator, inter_frame_rotation, pixels_to_vectors, rotation_angle_deg, vectors_to_pixels
from . import metrics
from .motion_profiles import camera_matrix


@dataclass
class Run:
    """One tracked sequence: MOT rows (K, 7) frame (from 1), id, x, y, w, h, conf; per-frame ego figures."""

    rows: np.ndarray
    frames: int
    seconds: float = 0.0
    rotation_errors_deg: list[float] = field(default_factory=list)  # estimate against truth, reliable frames
    unreliable: int = 0
    estimate_ms: list[float] = field(default_factory=list)
    times: list[float] = field(default_factory=list)  # media time of each frame, seconds
    detections: int = 0  # detector calls ("async": fewer than frames)
    sources: list[str] = field(default_factory=list)  # where each frame's rotation came from (EgoMotion.source)


def clip_frames(path: Path, divisor: int = 1, max_frames: int | None = None) -> Iterator[tuple[int, float, np.ndarray]]:
    """(source index, time s, BGR frame) of every ``divisor``-th frame of a video."""
    cap = cv2.VideoCapture(str(path))
    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    index = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok or (max_frames is not None and index >= max_frames):
                return
            if index % divisor == 0:
                yield index, index / fps, frame
            index += 1
    finally:
        cap.release()


def effective_orientation(profile: str, t: float, mounted_inverted: bool) -> np.ndarray:
    """The camera's orientation as the pipeline sees it: after an upside-down mount is turned upright (C M^T)."""
    C = camera_matrix(profile, t)
    return C @ INVERTED.T if mounted_inverted else C


def track(
    cfg: ApplianceConfig,
    frames: Iterator[tuple[int, float, np.ndarray]],
    fps: float,
    profile: str = "static",
    mounted_inverted: bool = False,
    detection: str = "every",
    external: Sequence[np.ndarray | None] | None = None,
) -> Run:
    """Track the clip as the moving camera of ``profile`` delivers it (the static clip for ``static``).

    ``detection``: "every" detects in every frame, on time; "async" as the daemon's
    detection worker does in real time: a detection starts when the previous one
    is done, and its result is applied as many frames later as it took (measured,
    at ``fps``), as a delayed measurement.

    ``external``: the camera's orientation (3, 3) from outside the images (a flight controller's
    attitude), or None, for each source index of the clip: given to the pipeline as the daemon gives it.
    """
    import math
    import time

    rotator, pipe = EquirectRotator(cache_size=2), Pipeline(cfg, fps=fps)
    rows, k, prev_C = [], 0, None
    pending: tuple[int, DetectionResult] | None = None  # (the frame it is ready at, the result)
    run = Run(np.zeros((0, 7)), 0)
    start = time.perf_counter()
    try:
        for k, (src, t, world) in enumerate(frames):
            outside = None if external is None else external[src]
            C = camera_matrix(profile, t)
            image = world if profile == "static" else rotator.apply(world, C.T)  # what the camera sees: v = C^T w
            if mounted_inverted:
                image = rotator.apply(image, INVERTED)  # the mount correction of camera.mount.MountedSource
            if detection == "every":
                result = pipe.process(image, k, t, external=outside)
            else:
                if pending is not None and k >= pending[0]:
                    pipe.apply_detection(pending[1])
                    pending = None
                result, job = pipe.track(image, k, t, outside, start_detection=pending is None)
                if job is not None:
                    t0 = time.perf_counter()
                    done = pipe.run_detection(job)
                    pending = (k + max(1, math.ceil((time.perf_counter() - t0) * fps)), done)
                    run.detections += 1
            C_eff = C @ INVERTED.T if mounted_inverted else C
            if prev_C is not None and result.ego.source in ("image", "none"):
                if result.ego.reliable:
                    truth = inter_frame_rotation(prev_C, C_eff)
                    run.rotation_errors_deg.append(rotation_angle_deg(result.ego.rotation.T @ truth))
                else:
                    run.unreliable += 1
                run.estimate_ms.append(result.ego.estimate_ms)
            prev_C = C_eff
            run.times.append(t)
            run.sources.append(result.ego.source)
            rows += [(k + 1, tr.id, *tr.box, tr.confidence) for tr in result.tracks]
    finally:
        pipe.close()
    run.rows = np.array(rows, dtype=np.float64).reshape(-1, 7)
    run.frames = k + 1
    run.seconds = time.perf_counter() - start
    return run


def rotate_rows(rows: np.ndarray, orientations: list[np.ndarray], width: int, height: int) -> np.ndarray:
    """Static-run rows moved to where the camera's rotation puts them: center v -> C^T v, size kept.

    ``orientations[k]``: the camera's orientation C (3, 3) at frame k + 1.
    """
    out = rows.copy()
    for f in np.unique(rows[:, 0]).astype(int):
        sel = rows[:, 0] == f
        b = rows[sel, 2:6]
        v = pixels_to_vectors(np.mod(b[:, 0] + b[:, 2] / 2, width), b[:, 1] + b[:, 3] / 2, width, height)
        x, y = vectors_to_pixels(v @ orientations[f - 1], width, height)  # rows of (C^T v)^T = v^T C
        out[sel, 2] = np.mod(x - b[:, 2] / 2, width)
        out[sel, 3] = y - b[:, 3] / 2
    return out


def ids_per_person(ref: np.ndarray, res: np.ndarray, width: int, min_iou: float = 0.3) -> dict[int, list[int]]:
    """{reference id: result ids in order of appearance} matched frame by frame (Hungarian on cylinder IoU)."""
    out: dict[int, list[int]] = {}
    for f in np.unique(ref[:, 0]).astype(int):
        g, r = ref[ref[:, 0] == f], res[res[:, 0] == f]
        if not len(r):
            continue
        iou = geometry.cylinder_iou(g[:, 2:6], r[:, 2:6], width)
        for i, j in zip(*linear_sum_assignment(-iou)):
            if iou[i, j] >= min_iou:
                seq = out.setdefault(int(g[i, 1]), [])
                if not seq or seq[-1] != int(r[j, 1]):
                    seq.append(int(r[j, 1]))
    return out


def score(ref: np.ndarray, res: np.ndarray, width: int, frames: int) -> dict:
    """MOTA, IDF1, IDSW of ``res`` against ``ref`` on the cylinder (TrackEval, as ``appliance eval --width``)."""
    gt = ref.copy()
    gt[:, 6] = 1.0
    row = metrics.table_row(metrics.evaluate_sequence("run", gt, res, width=float(width), num_frames=frames))
    return {k: row[k] for k in ("MOTA", "IDF1", "IDSW", "Rcll", "Prcn")}


def config_with(cfg: ApplianceConfig, compensate: bool) -> ApplianceConfig:
    return with_overrides(cfg, ego={"enabled": compensate})
