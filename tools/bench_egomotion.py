#!/usr/bin/env python3
"""Speed and accuracy of the camera-rotation estimator (appliance.vision.egomotion).

    python tools/bench_egomotion.py [--frames 300] [--profile drone]        # speed
    python tools/bench_egomotion.py --footage /tmp/robot.mp4 [/tmp/drone.mp4 ...]  # accuracy (and speed)

Speed: the first ``--frames`` frames of the meeting clip (or ``--input``) are rendered in memory under
the motion profile (rendering is not timed), then ``RotationEstimator.estimate`` runs on each; its own
time (downscale included) is reported as median / 95th percentile / max ms per frame.

Accuracy: for footage written by tools/make_moving_footage.py (ground truth in the CSV beside it), the
error of a frame is the angle of ``R_est.T @ R_true`` in degrees, over the frames declared reliable;
also reported: the fraction declared unreliable, and the error over all frames counting an unreliable
frame's identity as its estimate.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
from pathlib import Path

import cv2
import numpy as np

from appliance.evaluation.motion_profiles import MOTION_PROFILES, camera_matrix
from appliance.rotation import EquirectRotator, rotation_angle_deg, ypr_to_matrix
from appliance.vision.egomotion import RotationEstimator

PROJECT_ROOT = Path(__file__).resolve().parent.parent


def default_input() -> Path:
    shared = Path(os.environ["APPLIANCE_SHARED"]) if os.environ.get("APPLIANCE_SHARED") else PROJECT_ROOT.parent / "shared"
    return shared / "media" / "app360_meeting.mp4"


def percentiles(values: list[float]) -> str:
    if not values:
        return "median -, p95 -, max -"
    v = np.asarray(values)
    return f"median {np.median(v):.3f}, p95 {np.percentile(v, 95):.3f}, max {v.max():.3f}"


def speed(src: Path, frames: int, profile: str) -> int:
    cap = cv2.VideoCapture(str(src))
    fps = cap.get(cv2.CAP_PROP_FPS) or 29.97
    rotator = EquirectRotator(cache_size=1)
    imgs = []
    while len(imgs) < frames:
        ok, f = cap.read()
        if not ok:
            break
        imgs.append(rotator.apply(f, camera_matrix(profile, len(imgs) / fps).T))
    cap.release()
    if len(imgs) < 2:
        print(f"cannot read frames from {src}", file=sys.stderr)
        return 2
    est = RotationEstimator()
    ms = [est.estimate(img).ms for img in imgs][1:]
    h, w = imgs[0].shape[:2]
    print(f"speed: {len(ms)} frames {w}x{h}, profile {profile}, cv2 threads {cv2.getNumThreads()}: ms per frame {percentiles(ms)}")
    return 0


def accuracy(paths: list[str]) -> int:
    for path in paths:
        truth_path = Path(path).with_suffix(".csv")
        with open(truth_path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        cap = cv2.VideoCapture(path)
        est = RotationEstimator()
        errs, errs_all, ms, unreliable, methods = [], [], [], 0, {}
        reasons: dict[str, int] = {}
        for k, row in enumerate(rows):
            ok, frame = cap.read()
            if not ok:
                break
            e = est.estimate(frame)
            if k == 0:
                continue
            R_true = ypr_to_matrix(float(row["d_yaw_deg"]), float(row["d_pitch_deg"]), float(row["d_roll_deg"]))
            err = rotation_angle_deg(e.matrix.T @ R_true)
            ms.append(e.ms)
            errs_all.append(err)
            methods[e.method] = methods.get(e.method, 0) + 1
            if e.reliable:
                errs.append(err)
            else:
                unreliable += 1
                key = e.reason.split(" (")[0]
                reasons[key] = reasons.get(key, 0) + 1
        cap.release()
        n = len(errs_all)
        print(f"{Path(path).name}: {n} frame pairs, unreliable {unreliable}/{n} ({100.0 * unreliable / max(1, n):.1f} %) {reasons or ''}")
        print(f"    error deg (reliable frames): {percentiles(errs)}; methods {methods}")
        print(f"    error deg (all frames, identity when unreliable): {percentiles(errs_all)}")
        print(f"    ms per frame: {percentiles(ms)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--footage", nargs="+", help="mp4 files from make_moving_footage.py (CSV beside each)")
    p.add_argument("--input", help="clip for the speed run (default: the shared meeting clip)")
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--profile", default="drone", choices=MOTION_PROFILES, help="motion for the speed run")
    p.add_argument("--threads", type=int, default=0, help="cv2.setNumThreads (0: leave OpenCV's default)")
    args = p.parse_args(argv)
    if args.threads:
        cv2.setNumThreads(args.threads)
    if args.footage:
        return accuracy(args.footage)
    return speed(Path(args.input) if args.input else default_input(), args.frames, args.profile)


if __name__ == "__main__":
    sys.exit(main())
