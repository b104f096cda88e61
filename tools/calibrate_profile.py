#!/usr/bin/env python3
"""Refine a camera profile's lens centers, radii and rotation from real dual-fisheye frames.

    python tools/calibrate_profile.py --input DUAL.mp4 --profile theta-s --output my-theta.toml [--frames 8]

Frames are taken evenly from the video; the refined profile is written as TOML,
named after the output file. The disagreement between the two lenses in the
band they share (mean absolute difference, 0-255) is printed before and after.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from appliance.camera.calibrate import calibrate, profile_toml  # noqa: E402
from appliance.camera.profiles import load_profile  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--input", required=True)
    p.add_argument("--profile", required=True, help="starting profile (name or .toml path)")
    p.add_argument("--output", required=True, help="refined profile .toml to write")
    p.add_argument("--frames", type=int, default=8)
    args = p.parse_args()
    cap = cv2.VideoCapture(args.input)
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    frames = []
    for k in range(args.frames):
        if n:
            cap.set(cv2.CAP_PROP_POS_FRAMES, int(k * n / args.frames))
        ok, f = cap.read()
        if ok:
            frames.append(f)
    if not frames:
        print(f"error: no frames could be read from {args.input}", file=sys.stderr)
        return 2
    start = load_profile(args.profile)
    refined, before, after = calibrate(start, frames)
    out = Path(args.output)
    refined = refined.model_copy(update={"name": out.stem, "description": f"{start.description} (calibrated on {Path(args.input).name})"})
    out.write_text(profile_toml(refined))
    print(f"disagreement in the shared band: {before:.2f} -> {after:.2f}; profile -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
