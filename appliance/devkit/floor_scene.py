"""Where people stand, on footage of known geometry: ``camera.synthetic.OverheadScene`` with eight still people (one
at each of 1, 2, 4 and 8 m with their feet visible, one at each with everything below a table's height hidden), found
by the red stand-in, and the distance between each published floor position and the truth. The measurement of
tools/ground_check.py and of the tests that check it."""

from __future__ import annotations

import math

import numpy as np

from appliance.camera.synthetic import GroundWalker, OverheadScene
from appliance.charts import SphereBoxes, angles_to_directions, directions_to_angles
from appliance.config import ApplianceConfig, with_overrides
from appliance.pipeline import Pipeline
from appliance.vision.detections import Detections

from .blobs import red_detector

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


def floor_position_errors(height_m: float, frames: int, edge_noise_deg: float = 0.0) -> list[dict]:
    """Per person: the camera's height, their distance, whether their feet are hidden, and the error of their floor
    position after the first ten frames (median, p95, metres) beside its predicted one-sigma (``uncertainty_m``)."""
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
