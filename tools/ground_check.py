#!/usr/bin/env python3
"""Where people stand, measured on footage of known geometry: the distance error at 1, 2, 4 and 8 m.

    python tools/ground_check.py [--heights 4,1] [--frames 60] [--edge-noise-deg 0.6] [--json]

Footage: ``camera.synthetic.OverheadScene`` with a camera 4 m above the floor (a mast, a ceiling) and
1 m above it (a ground robot), and eight people standing still: one at each of 1, 2, 4 and 8 m with their
feet visible, and one at each distance with everything below 0.9 m hidden (as behind a table). The
people are red cylinders (1.7 m tall, 0.5 m wide) found by the test suite's stand-in model, so this
measures the geometry (boxes to directions, directions to the floor, the floor filter), not a model. The
stand-in finds each cylinder exactly, so each box's top and bottom edge is moved by Gaussian noise of
``--edge-noise-deg`` (0.6 degrees, what ``ground.edge_std_deg`` assumes of a real detector; 0: none), seeded.
Per person and frame after the first ten: the distance between the published position (``ground``, the
camera frame) and the truth. The predicted one-sigma error (``uncertainty_m``) is printed beside it: at
the horizon a foot point's error grows with the square of the distance.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from appliance.camera.synthetic import GroundWalker, OverheadScene
from appliance.charts import SphereBoxes, angles_to_directions, directions_to_angles
from appliance.config import ApplianceConfig, with_overrides
from appliance.devkit.blobs import red_detector
from appliance.pipeline import Pipeline
from appliance.vision.detections import Detections

DISTANCES = (1.0, 2.0, 4.0, 8.0)
TABLE_M = 0.9


def people() -> list[tuple[GroundWalker, float, bool]]:
    """Eight people, 22.5 degrees apart so that none hides another: (walker, distance, feet hidden)."""
    out = []
    for k, (d, hidden) in enumerate((d, hidden) for hidden in (False, True) for d in DISTANCES):
        yaw = math.radians(-157.5 + 45.0 * k)
        out.append((GroundWalker(d * math.sin(yaw), d * math.cos(yaw), 0.0, 0.0, hidden_below_m=TABLE_M if hidden else 0.0), d, hidden))
    return out


class NoisyEdges:
    """A detector whose boxes' top and bottom edges move by Gaussian noise of ``std_deg`` degrees (panorama and sphere alike)."""

    def __init__(self, detector, std_deg: float, seed: int = 0):
        self.detector, self.std_deg, self.rng = detector, std_deg, np.random.default_rng(seed)

    def __getattr__(self, name):
        return getattr(self.detector, name)

    def detect(self, frame, tiles=None):
        dets = self.detector.detect(frame) if tiles is None else self.detector.detect(frame, tiles)
        n = len(dets)
        if not n or not self.std_deg:
            return dets
        top, bottom = self.rng.normal(0.0, self.std_deg, (2, n))  # degrees, up positive
        px = frame.shape[0] / 180.0
        boxes = dets.boxes.copy()
        boxes[:, 1] -= top * px
        boxes[:, 3] += (top - bottom) * px
        sphere = dets.sphere
        if sphere is not None:
            yaw, pitch = directions_to_angles(sphere.centres)
            sizes = sphere.sizes_deg.copy()
            sizes[:, 1] = np.maximum(sizes[:, 1] + top - bottom, 0.1)
            sphere = SphereBoxes(angles_to_directions(yaw, np.clip(pitch + (top + bottom) / 2.0, -90.0, 90.0)), sizes)
        return Detections(boxes, dets.scores, dets.tiles, sphere)


def run(height_m: float, frames: int, edge_noise_deg: float = 0.0) -> list[dict]:
    walkers = people()
    scene = OverheadScene(
        width=1920, height=960, camera_height_m=height_m, walkers=[w for w, _, _ in walkers], frames=frames, circle_rad_s=0.0
    )
    cfg = with_overrides(
        ApplianceConfig(),
        mount={"height_m": height_m},
        # a camera below the people's heads sees the heads of those near it above the band: "sphere" looks there
        detection={"coverage": "below" if height_m > 1.7 else "sphere"},
        ego={"enabled": False},
        reid={"enabled": False},
    )
    p = Pipeline(cfg, detector=NoisyEdges(red_detector(cfg), edge_noise_deg), embedder=None, fps=scene.fps)
    errors: dict[int, list[float]] = {k: [] for k in range(len(walkers))}
    sigmas: dict[int, list[float]] = {k: [] for k in range(len(walkers))}
    sources: dict[int, list[str]] = {k: [] for k in range(len(walkers))}
    for frame in scene:
        out = p.process(frame.image, frame.index, frame.timestamp)
        if frame.index < 10:
            continue
        for k, (wk, _, _) in enumerate(walkers):
            x, z = wk.position(frame.timestamp)
            truth = np.array([z, -x])  # the scene's z forward, x right -> the floor's x forward, y left
            yaw = math.degrees(math.atan2(x, z))
            near = sorted(
                (t for t in out.tracks if t.ground is not None and abs((t.yaw - yaw + 180.0) % 360.0 - 180.0) < 15.0),
                key=lambda t: abs((t.yaw - yaw + 180.0) % 360.0 - 180.0),
            )
            if near:
                g = near[0].ground
                assert g is not None
                errors[k].append(float(np.hypot(g.x_m - truth[0], g.y_m - truth[1])))
                sigmas[k].append(g.uncertainty_m)
                sources[k].append(g.source)
    rows = []
    for k, (_, d, hidden) in enumerate(walkers):
        e = np.array(errors[k])
        rows.append(
            {
                "height_m": height_m,
                "distance_m": d,
                "feet": "hidden" if hidden else "visible",
                "frames": len(e),
                "median_m": float(np.median(e)) if len(e) else None,
                "p95_m": float(np.percentile(e, 95)) if len(e) else None,
                "predicted_sigma_m": float(np.median(sigmas[k])) if sigmas[k] else None,
                "source": max(set(sources[k]), key=sources[k].count) if sources[k] else None,
            }
        )
    return rows


def f(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f} m"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--heights", default="4,1", help="camera heights in metres, comma-separated")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--edge-noise-deg", type=float, default=0.6, help="noise on each box edge, degrees (0: none)")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = ap.parse_args()
    rows = [r for hm in args.heights.split(",") for r in run(float(hm), args.frames, args.edge_noise_deg)]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print("| camera height | distance | feet | frames | median error | p95 error | predicted sigma | from |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['height_m']:g} m | {r['distance_m']:g} m | {r['feet']} | {r['frames']} | {f(r['median_m'])} | {f(r['p95_m'])} |"
            f" {f(r['predicted_sigma_m'])} | {r['source']} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
