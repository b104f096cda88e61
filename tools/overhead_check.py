#!/usr/bin/env python3
"""People on the ground seen from above: detection recall and precision, and IDs, per detection.coverage.

    python tools/overhead_check.py [--heights 3,6,10] [--frames 150] [--charts 50,90] [--pole-view-size N]

Footage: ``camera.synthetic.OverheadScene``, a camera 3 to 10 m above a tiled floor (a drone, a mast, a
ceiling) with three people: one walks straight under the camera (0.2 m beside the point below it), one
circles it at 4 m, one stands 7 m away. The people are pure red cylinders, found by the test suite's
stand-in model (``appliance.devkit.blobs.RedBlobBackend``: connected red regions in each section or view),
so what is measured is the geometry (where each coverage can see, how boxes are carried to the sphere
and merged, how tracks live near the nadir), not a model's skill. Truth: each person's centre (half their
height up) and angular size. A detection matches a person when its centre (on the sphere) lies within
half the person's larger angular size of theirs (greedy, nearest first); a track follows a person in a
frame where it is the nearest within their larger size. ``--charts``: ``tracker.chart_beyond_deg``
values to compare (90: tracks stay in panorama pixels everywhere). ``--pole-view-size``: ``detection.views.pole_size``
(default: the config's).
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from appliance.camera.synthetic import OverheadScene
from appliance.charts import SphereBoxes
from appliance.charts import angles_to_directions as direction
from appliance.devkit.blobs import overhead_pipeline

COVERAGES = ("band", "below", "sphere")


def run(coverage: str, height_m: float, frames: int, charts: float, pole_view_size: int | None = None) -> dict:
    scene = OverheadScene(camera_height_m=height_m, frames=frames)
    p = overhead_pipeline(coverage, charts, **({} if pole_view_size is None else {"views": {"pole_size": pole_view_size}}))
    w, h = scene.size
    found = people = matched = dets = 0
    ids: dict[int, set[int]] = {}
    tracked = {k: 0 for k in range(len(scene.walkers))}
    for frame in scene:
        out = p.process(frame.image, frame.index, frame.timestamp)
        truth = scene.truth(frame.timestamp)
        ref = np.array([direction(y, pt) for y, pt, _, _ in truth])
        reach = np.array([0.5 * max(wd, hd) for _, _, wd, hd in truth])
        sphere = out.detections.sphere or SphereBoxes.from_panorama(out.detections.boxes, w, h)
        ang = np.degrees(np.arccos(np.clip(ref @ sphere.centres.T, -1.0, 1.0))) if len(sphere) else np.zeros((len(ref), 0))
        pairs = sorted((ang[i, j], i, j) for i in range(len(ref)) for j in range(ang.shape[1]) if ang[i, j] < reach[i])
        used_r: set[int] = set()
        used_d: set[int] = set()
        for _, i, j in pairs:
            if i not in used_r and j not in used_d:
                used_r.add(i)
                used_d.add(j)
        found, people, matched, dets = found + len(used_r), people + len(ref), matched + len(used_d), dets + len(sphere)
        for k, r in enumerate(ref):
            near = [(math.degrees(math.acos(max(-1.0, min(1.0, float(direction(v.yaw, v.pitch) @ r))))), v.id) for v in out.tracks]
            near = [n for n in near if n[0] < 2 * reach[k]]
            if near:
                ids.setdefault(k, set()).add(min(near)[1])
                tracked[k] += 1
    p.close()
    return {
        "recall": found / max(people, 1),
        "precision": matched / max(dets, 1),
        "walker_ids": len(ids.get(0, set())),
        "ids": [len(ids.get(k, set())) for k in range(len(scene.walkers))],
        "walker_tracked": tracked[0] / frames,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--heights", default="3,6,10")
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--charts", default="50,90")
    ap.add_argument("--pole-view-size", type=int, default=None)
    args = ap.parse_args()
    heights = [float(v) for v in args.heights.split(",")]
    charts = [float(v) for v in args.charts.split(",")]
    print(f"overhead scene, 960x480, {args.frames} frames at 15 fps; three people, one walking under the camera")
    print(
        f"{'height':>7s} {'coverage':9s} {'charts':>7s} {'recall':>7s} {'precision':>10s} {'walker ids':>11s} {'walker tracked':>15s}  ids per person"
    )
    for hm in heights:
        for c in COVERAGES:
            for ch in charts if c != "band" else charts[:1]:
                r = run(c, hm, args.frames, ch, args.pole_view_size)
                print(
                    f"{hm:6.0f}m {c:9s} {ch:7.0f} {r['recall']:7.2f} {r['precision']:10.2f} {r['walker_ids']:11d} "
                    f"{r['walker_tracked']:15.2f}  {r['ids']}"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
