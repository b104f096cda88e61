#!/usr/bin/env python3
"""How the detector copes with people lying at an angle: what a view of the nadir shows from above.

    python tools/pole_rotation_check.py [--frames 30] [--angles 0,30,45,60,90,135,180]

Seen from above, people lie radially around the nadir, head outward: in one view of the nadir a person
at azimuth a lies turned by a from upright. ``detection.views.pole_rotations = K`` renders the nadir (and the
zenith) in K views turned in steps of 360/K and keeps each box from the view where the person is within
180/K (+10) degrees of upright. Which K is worth its cost depends on how fast the model's recall falls
with the angle, measured here on real people: for each person the band finds (score >= 0.5) in frames
of the shared meeting clip, a 416x416 perspective view centred on them (the person about 45% of its
height) is rendered turned by each angle, and the shared model is run on it; a person counts as found
when a box's centre lies within a quarter of their height of the view's centre.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from appliance import geometry
from appliance.camera.stills import sample_frames
from appliance.config import ApplianceConfig, with_overrides
from appliance.perspective import View, ViewRenderer
from appliance.resources import default_media, shared_dir
from appliance.vision.coverage import CoverageDetector
from appliance.vision.factory import build_detector


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--angles", default="0,30,45,60,90,135,180")
    args = ap.parse_args()
    clip = default_media()
    if clip is None:
        print("error: the meeting clip is not in ../shared/media", file=sys.stderr)
        return 2
    angles = [float(a) for a in args.angles.split(",")]
    cfg = with_overrides(ApplianceConfig(), models_dir=str(shared_dir() / "models"), detection={"coverage": "below"})
    detector = build_detector(cfg)
    if not isinstance(detector, CoverageDetector):
        print("error: the shared detector model is missing", file=sys.stderr)
        return 2
    backend, size = detector.backend, cfg.detection.views.size
    renderer = ViewRenderer(cache_size=len(angles) * 8)
    found = {a: 0 for a in angles}
    people = 0
    for frame in sample_frames(clip, args.frames):
        h, w = frame.shape[:2]
        dets = detector.band.detect(frame)
        for box, score in zip(dets.boxes, dets.scores):
            if score < 0.5:
                continue
            ((yaw, pitch),) = geometry.box_center_angles(box[None], w, h)
            height_deg = box[3] / h * 180.0
            fov = 2.0 * math.degrees(math.atan(math.tan(math.radians(height_deg / 2.0)) / 0.45))
            people += 1
            for a in angles:
                view = View(float(yaw), float(pitch), a, min(fov, 150.0), size, size)
                boxes = backend.infer(renderer.render(frame, view)[None], 1)[0]
                reach = 0.25 * 0.45 * size
                centres = boxes[:, :2] + boxes[:, 2:4] / 2.0 if len(boxes) else np.zeros((0, 2))
                found[a] += bool(len(centres) and (np.hypot(*(centres - size / 2.0).T) < reach).any())
    print(f"meeting clip, {args.frames} frames: {people} people (band score >= 0.5), each in a view turned by each angle")
    print("turned by (deg)  " + "".join(f"{a:>7.0f}" for a in angles))
    print("found            " + "".join(f"{found[a] / max(people, 1):7.2f}" for a in angles))
    detector.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
