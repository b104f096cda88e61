#!/usr/bin/env python3
"""Test footage of a moving camera: the real meeting clip re-rendered under a known rotation per frame.

    python tools/make_moving_footage.py --profile robot --output /tmp/robot.mp4 [--fps-divisor 2] [--max-frames N]

The input (default ``$APPLIANCE_SHARED/media/app360_meeting.mp4``, else ``../shared/media/...`` beside the
project) is treated as world-aligned. Each frame is rendered as seen by a camera with orientation
``C(t) = ypr_to_matrix(yaw, pitch, roll)`` (camera-to-world) with ``EquirectRotator`` and ``R = C.T``,
and written as mp4 (mp4v). A CSV beside it (same name, ``.csv``; or ``--csv``) holds the ground truth:

    frame, source_frame, time_s, yaw_deg, pitch_deg, roll_deg, d_yaw_deg, d_pitch_deg, d_roll_deg

``yaw/pitch/roll`` are the camera's absolute orientation (yaw continuous, not wrapped); ``d_*`` are the inter-frame rotation
``R = C_cur.T @ C_prev`` as yaw/pitch/roll (``v_cur = R @ v_prev`` for static directions; zeros on frame 0).
With ``--fps-divisor k`` only every k-th source frame is kept, the inter-frame rotation is between kept
frames and the output's frame rate is the source's divided by k (29.97 -> 14.985 for k = 2).

Profiles (``appliance.evaluation.motion_profiles.camera_orientation(profile, t)``, t = source frame / source fps, degrees):

* ``static``: yaw = pitch = roll = 0 (control).
* ``robot``: a robot turning on the spot, yaw only, a repeating 5.225 s cycle; in each turn the yaw rate
  is a trapezoid with linear ramps of the given length at both ends (0 = abrupt start and stop):
  rest 1.0 s; turn +90 deg at 180 deg/s, no ramp (0.5 s); rest 0.8 s; turn -135 deg at 120 deg/s peak,
  0.25 s ramps (1.375 s); rest 0.7 s; turn +45 deg at 60 deg/s peak, 0.1 s ramps (0.85 s). Net turn 0.
* ``drone``: yaw = 60 sin(2 pi 0.3 t), pitch = 10 sin(2 pi 0.7 t + 0.5), roll = 10 sin(2 pi 0.9 t + 1.0).
* ``inverted``: an upside-down mount: roll = 180 constant, pitch = 0, yaw = 20 t (20 deg/s).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
from pathlib import Path

import cv2

from appliance.evaluation.motion_profiles import (
    DRONE_PITCH,
    DRONE_ROLL,
    DRONE_YAW,
    INVERTED_YAW_RATE,
    MOTION_PROFILES,
    ROBOT_SEGMENTS,
    camera_matrix,
    camera_orientation,
)
from appliance.rotation import EquirectRotator, inter_frame_rotation, matrix_to_ypr

PROJECT_ROOT = Path(__file__).resolve().parent.parent
CSV_COLUMNS = ["frame", "source_frame", "time_s", "yaw_deg", "pitch_deg", "roll_deg", "d_yaw_deg", "d_pitch_deg", "d_roll_deg"]


def default_input() -> Path:
    """The meeting clip in ``$APPLIANCE_SHARED`` or in ``../shared`` beside the project."""
    shared = Path(os.environ["APPLIANCE_SHARED"]) if os.environ.get("APPLIANCE_SHARED") else PROJECT_ROOT.parent / "shared"
    return shared / "media" / "app360_meeting.mp4"


def describe(profile: str) -> str:
    """The profile's parameters, one line."""
    if profile == "static":
        return "static: yaw = pitch = roll = 0"
    if profile == "robot":
        parts = []
        for duration, peak, ramp in ROBOT_SEGMENTS:
            if peak == 0:
                parts.append(f"rest {duration} s")
            else:
                turned = peak * (duration - min(ramp, duration / 2))
                parts.append(f"turn {turned:+g} deg at {abs(peak):g} deg/s peak, ramps {ramp} s ({duration} s)")
        return f"robot (yaw only, cycle {sum(s[0] for s in ROBOT_SEGMENTS):g} s): " + "; ".join(parts)
    if profile == "drone":

        def sine(name: str, p: tuple[float, float, float]) -> str:
            return f"{name} = {p[0]:g} sin(2 pi {p[1]:g} t + {p[2]:g})"

        return "drone: " + ", ".join([sine("yaw", DRONE_YAW), sine("pitch", DRONE_PITCH), sine("roll", DRONE_ROLL)])
    if profile == "inverted":
        return f"inverted: roll = 180, pitch = 0, yaw = {INVERTED_YAW_RATE:g} t"
    raise ValueError(profile)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--profile", required=True, choices=MOTION_PROFILES)
    p.add_argument("--output", required=True, help="mp4 to write (keep it out of the repository, e.g. /tmp/robot.mp4)")
    p.add_argument("--csv", help="ground-truth CSV (default: the output with .csv)")
    p.add_argument("--input", help="equirect source clip (default: the shared meeting clip)")
    p.add_argument("--fps-divisor", type=int, default=1, help="keep every k-th source frame")
    p.add_argument("--max-frames", type=int, default=0, help="stop after this many output frames (0: all)")
    args = p.parse_args(argv)
    if args.fps_divisor < 1:
        p.error("--fps-divisor must be at least 1")
    src = Path(args.input) if args.input else default_input()
    cap = cv2.VideoCapture(str(src))
    if not cap.isOpened():
        print(f"cannot open {src} (set APPLIANCE_SHARED to the shared folder or pass --input)", file=sys.stderr)
        return 2
    fps = cap.get(cv2.CAP_PROP_FPS) or 29.97
    out_fps = fps / args.fps_divisor
    out_path = Path(args.output)
    csv_path = Path(args.csv) if args.csv else out_path.with_suffix(".csv")
    print(describe(args.profile))
    print(f"source {src} at {fps:.3f} fps, keeping every {args.fps_divisor}; output {out_path} at {out_fps:.3f} fps; truth {csv_path}")
    rotator = EquirectRotator(cache_size=2)
    writer = None
    written = 0
    C_prev = None
    with open(csv_path, "w", newline="") as fh:
        table = csv.writer(fh)
        table.writerow(CSV_COLUMNS)
        i = -1
        while not args.max_frames or written < args.max_frames:
            ok, frame = cap.read()
            if not ok:
                break
            i += 1
            if i % args.fps_divisor:
                continue
            t = i / fps
            C = camera_matrix(args.profile, t)
            img = rotator.apply(frame, C.T)
            if writer is None:
                h, w = img.shape[:2]
                writer = cv2.VideoWriter(str(out_path), cv2.VideoWriter_fourcc(*"mp4v"), out_fps, (w, h))
                if not writer.isOpened():
                    print(f"cannot write {out_path}", file=sys.stderr)
                    return 2
            writer.write(img)
            d = matrix_to_ypr(inter_frame_rotation(C_prev, C)) if C_prev is not None else (0.0, 0.0, 0.0)
            table.writerow([written, i, f"{t:.6f}", *(f"{v:.6f}" for v in camera_orientation(args.profile, t)), *(f"{v:.6f}" for v in d)])
            C_prev = C
            written += 1
    cap.release()
    if writer is not None:
        writer.release()
    print(f"wrote {written} frames")
    return 0 if written else 1


if __name__ == "__main__":
    sys.exit(main())
