#!/usr/bin/env python3
"""Does the camera's heading hold still? The world orientation of ``CameraMotion`` over a long replay of the
static meeting clip, and against the known truth on the moving-platform profiles.

    python tools/heading_check.py [--static-seconds 3600] [--moving-seconds 60] [--profiles robot,drone,inverted]
                                  [--rates 30] [--modes keyframes,consecutive] [--people pipeline|none] [--blank 5,3]

About 25 minutes on two cores with the defaults (the hour of static frames twice, three profiles rendered).

Static: the meeting clip (a camera that does not move), looped for ``--static-seconds`` of frame time at its
29.97 fps, each loop a new run (``CameraMotion.reset()``, as the pipeline does when a file starts over). The
truth is the start: printed are the orientation's yaw, pitch and roll and its angle from the start at
1, 10, 30 and 60 minutes (or the end), and the largest over the replay.

Moving: the clip re-rendered as the camera of each profile sees it (``appliance.evaluation.motion_profiles``;
``inverted`` turned upright first, as the mount correction does), the clip looped under one continuous
camera motion for ``--moving-seconds``. Each profile comes back to its start orientation periodically
(robot: every 5.225 s cycle, drone: every 10 s, inverted: every 18 s); "return" is the orientation's error
at those frames (the largest and the last), "run" over every frame (p50 / p95 / max), "step" the error of
the per-frame rotation the tracks are carried through (p50 / p95), "covered" the fraction of frames whose
error is within ``uncertainty_deg``. ``--blank 5,3`` puts 3 grey frames (nothing to measure: unsure) into the
moving footage every 5 s, while the camera goes on turning.

Modes: ``keyframes`` (measured against key frames, the default estimator) and ``consecutive`` (the rotation
between consecutive frames, integrated: ``RotationEstimator(key_frames=False)``, as before key frames).

People: the estimator is given the boxes of the people as the pipeline gives them (``--people pipeline``:
recorded by tracking the clip once, about a minute; on the moving profiles moved to where the rotation puts
them), or none. The replay feeds the estimator's own work images (``work_image``), so it runs much faster than
real time.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from appliance.camera.mount import INVERTED
from appliance.config import ApplianceConfig, EgoConfig
from appliance.evaluation import moving
from appliance.evaluation.motion_profiles import ROBOT_SEGMENTS, camera_matrix
from appliance.pipeline import CameraMotion
from appliance.resources import default_media
from appliance.rotation import EquirectRotator, matrix_to_ypr, pixels_to_vectors, rotation_angle_deg, vectors_to_pixels
from appliance.vision.egomotion import RotationEstimator, work_image

FPS = 29.97
#: seconds after which each profile's camera is back at its start orientation
RETURN_PERIOD_S = {"robot": sum(s[0] for s in ROBOT_SEGMENTS), "drone": 10.0, "inverted": 18.0}


def people_boxes(clip: Path) -> list[np.ndarray | None]:
    """Per frame of the clip, the boxes (N, 4) full-frame pixels the pipeline gives the estimator (people, widened)."""
    from appliance.pipeline import Pipeline

    pipe = Pipeline(ApplianceConfig(), fps=FPS)
    boxes: list[np.ndarray | None] = []
    update = pipe.motion.update

    def record(image, dt, exclude_boxes=None, external=None):
        boxes.append(None if exclude_boxes is None else np.array(exclude_boxes, dtype=np.float64))
        return update(image, dt, exclude_boxes, external)

    pipe.motion.update = record  # type: ignore[method-assign]
    try:
        for k, t, frame in moving.clip_frames(clip):
            pipe.process(frame, k, t)
    finally:
        pipe.close()
    return boxes


def turn_boxes(boxes: np.ndarray | None, C: np.ndarray, width: int, height: int) -> np.ndarray | None:
    """World-aligned boxes moved to where a camera of orientation C sees them (centre v -> C^T v, size kept)."""
    if boxes is None or len(boxes) == 0:
        return boxes
    b = boxes.copy()
    v = pixels_to_vectors(np.mod(b[:, 0] + b[:, 2] / 2, width), b[:, 1] + b[:, 3] / 2, width, height)
    x, y = vectors_to_pixels(v @ C, width, height)
    b[:, 0] = np.mod(x - b[:, 2] / 2, width)
    b[:, 1] = y - b[:, 3] / 2
    return b


def motion(mode: str, cfg: EgoConfig) -> CameraMotion:
    est = RotationEstimator(
        work_width=cfg.work_width, max_features=cfg.max_features, pole_limit_deg=cfg.pole_limit_deg, key_frames=mode == "keyframes"
    )
    return CameraMotion(cfg, estimator=est)


def static_replay(mode: str, work: list[np.ndarray], boxes: list[np.ndarray | None], seconds: float, cfg: EgoConfig) -> None:
    n = len(work)
    total = int(round(seconds * FPS))
    marks = {int(round(m * 60 * FPS)) - 1: f"{m:g} min" for m in (1, 10, 30, 60) if m * 60 <= seconds}
    marks[total - 1] = f"{total / FPS / 60:.1f} min"
    cam = motion(mode, cfg)
    worst, worst_u, unsure = 0.0, 0.0, 0
    t0 = time.perf_counter()
    for k in range(total):
        i = k % n
        if i == 0 and k > 0:
            cam.reset()  # the pipeline's new run when the file starts over
        ego = cam.update(work[i], 1.0 / FPS, boxes[i])
        angle = rotation_angle_deg(ego.orientation)
        worst, worst_u = max(worst, angle), max(worst_u, ego.uncertainty_deg)
        unsure += not ego.reliable
        if k in marks:
            yaw, pitch, roll = matrix_to_ypr(ego.orientation)
            print(
                f"  {mode:<12}{marks[k]:>9}  yaw {yaw:+8.3f}  pitch {pitch:+8.3f}  roll {roll:+8.3f}  off {angle:7.3f} deg"
                f"  (largest {worst:.3f})  uncertainty {ego.uncertainty_deg:.3f} (largest {worst_u:.3f})"
                f"  unsure {unsure / (k + 1):.2%}  key frames {getattr(cam.estimator, 'keys_made', 0)}"
                f"  [{time.perf_counter() - t0:.0f} s]",
                flush=True,
            )


def render_profile(
    profile: str, clip: Path, seconds: float, divisor: int, boxes: list[np.ndarray | None], width: int
) -> tuple[list[np.ndarray], list[np.ndarray | None], list[np.ndarray], float]:
    """Work images, boxes (work pixels) and true orientations (relative to the first frame) of a moving camera."""
    fps = FPS / divisor
    total = int(round(seconds * fps))
    rotator = EquirectRotator(cache_size=1)
    inverted = profile == "inverted"
    work: list[np.ndarray] = []
    wboxes: list[np.ndarray | None] = []
    truth: list[np.ndarray] = []
    C0 = moving.effective_orientation(profile, 0.0, inverted)
    while len(work) < total:
        for i, _, frame in moving.clip_frames(clip, divisor):
            if len(work) >= total:
                break
            t = len(work) / fps
            C = camera_matrix(profile, t)
            image = rotator.apply(frame, C.T)
            if inverted:
                image = rotator.apply(image, INVERTED)  # the mount correction
            C_eff = moving.effective_orientation(profile, t, inverted)
            H, W = frame.shape[:2]
            img = work_image(image, width)
            work.append(img)
            b = turn_boxes(boxes[i] if i < len(boxes) else None, C_eff, W, H)
            wboxes.append(None if b is None else b * (img.shape[1] / W))
            truth.append(C0.T @ C_eff)  # the world frame of CameraMotion is the camera's at the start
    return work, wboxes, truth, fps


def moving_replay(mode: str, profile: str, work, boxes, truth, fps: float, cfg: EgoConfig, blank: tuple[float, int] = (0.0, 0)) -> str:
    """One profile's figures; ``blank`` (every s, frames): that many grey frames replace the footage that often (unsure)."""
    cam = motion(mode, cfg)
    errors, steps, unc = [], [], []
    unsure = 0
    grey = np.full_like(work[0], 128)
    every = int(round(blank[0] * fps))
    for k, img in enumerate(work):
        if every and k >= every and k % every < blank[1]:
            img = grey
        ego = cam.update(img, 1.0 / fps, boxes[k])
        errors.append(rotation_angle_deg(truth[k].T @ ego.orientation))
        unc.append(ego.uncertainty_deg)
        if k > 0:
            true_step = truth[k].T @ truth[k - 1]  # v_cur = C_cur^T C_prev v_prev
            steps.append(rotation_angle_deg(ego.rotation.T @ true_step))
        unsure += k > 0 and not ego.reliable
    e, u = np.array(errors), np.array(unc)
    period = RETURN_PERIOD_S[profile]
    returns = [int(round(m * period * fps)) for m in range(1, int(len(work) / fps / period) + 1)]
    # a grey frame, and the one after it, measure nothing: the return is read where the camera is measured
    returns = [r for r in returns if r < len(work) and not (every and r >= every and r % every <= blank[1])]
    ret = e[returns] if returns else np.array([math.nan])
    keys = getattr(cam.estimator, "keys_made", 0)
    return (
        f"  {profile:<9}{fps:6.2f} {mode:<12} return max {ret.max():6.3f} last {ret[-1]:6.3f} ({len(returns)})"
        f"  run p50 {np.median(e):6.3f} p95 {np.percentile(e, 95):6.3f} max {e.max():6.3f}"
        f"  step p50 {np.median(steps):.4f} p95 {np.percentile(steps, 95):.4f}"
        f"  covered {np.mean(e <= u):7.2%}  uncertainty p50 {np.median(u):.3f} max {u.max():.3f}"
        f"  unsure {unsure / max(1, len(work) - 1):.1%}  key frames {keys}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", default=None, help="world-aligned equirect video (default: the shared meeting clip)")
    ap.add_argument("--static-seconds", type=float, default=3600.0, help="frame time of the static replay (0: none)")
    ap.add_argument("--moving-seconds", type=float, default=60.0, help="frame time of each moving profile (0: none)")
    ap.add_argument("--profiles", default="robot,drone,inverted")
    ap.add_argument("--rates", default="30", help="30: every frame of the clip; 15: every second frame")
    ap.add_argument("--modes", default="keyframes,consecutive")
    ap.add_argument("--people", choices=("pipeline", "none"), default="pipeline")
    ap.add_argument("--blank", default="0,0", help="EVERY_S,FRAMES: that many grey frames every EVERY_S seconds of the moving footage")
    args = ap.parse_args()
    clip = Path(args.source) if args.source else default_media()
    if clip is None or not clip.is_file():
        print("error: no clip (give --source or put the meeting clip in ../shared/media)", file=sys.stderr)
        return 2
    cfg = EgoConfig()
    modes = [m for m in args.modes.split(",") if m]
    every, count = args.blank.split(",")
    blank = (float(every), int(count))
    t0 = time.perf_counter()
    frames = [f for _, _, f in moving.clip_frames(clip)]
    H, W = frames[0].shape[:2]
    work = [work_image(f, cfg.work_width) for f in frames]
    del frames
    boxes: list[np.ndarray | None] = people_boxes(clip) if args.people == "pipeline" else [None] * len(work)
    scale = work[0].shape[1] / W
    wboxes = [None if b is None else b * scale for b in boxes]
    print(f"clip {clip.name}: {len(work)} frames {W}x{H}; people boxes: {args.people} [{time.perf_counter() - t0:.0f} s]")
    if args.static_seconds > 0:
        print(f"static camera, looped for {args.static_seconds:g} s of frame time (angle from the start, degrees):")
        for mode in modes:
            static_replay(mode, work, wboxes, args.static_seconds, cfg)
    if args.moving_seconds > 0:
        print(f"moving camera, {args.moving_seconds:g} s per profile (orientation error against the truth, degrees):")
        for rate in (int(r) for r in args.rates.split(",")):
            for profile in args.profiles.split(","):
                mwork, mboxes, truth, fps = render_profile(
                    profile, clip, args.moving_seconds, 1 if rate >= 30 else 2, boxes, cfg.work_width
                )
                for mode in modes:
                    print(moving_replay(mode, profile, mwork, mboxes, truth, fps, cfg, blank), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
