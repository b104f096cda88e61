"""The red stand-in model: a detector that finds pure red rectangles, frames with red people in them, and detectors and
pipelines on it (the tests' and the tools' scenes of red people: the geometry measured, not a model)."""

from __future__ import annotations

import cv2
import numpy as np

from appliance.config import ApplianceConfig, with_overrides
from appliance.pipeline import Pipeline
from appliance.vision.coverage import CoverageDetector
from appliance.vision.detect import SectionedDetector
from appliance.vision.factory import person_rules, zoom_check


class RedBlobBackend:
    """A stand-in detector that finds pure red rectangles in each section image."""

    name = "red"
    fixed_input_size = None
    provider = "cpu"

    def __init__(self) -> None:
        self.calls = 0
        self.images = 0

    def infer(self, images, intra_threads):
        self.calls += 1
        self.images += len(images)
        out = []
        for img in images:
            mask = ((img[..., 2] > 200) & (img[..., 1] < 50) & (img[..., 0] < 50)).astype(np.uint8)
            n, _, stats, _ = cv2.connectedComponentsWithStats(mask)
            out.append(np.array([[*stats[i, :4], 0.9] for i in range(1, n)], float).reshape(-1, 5))
        return out


def frame_with_red(boxes, w=1280, h=720):
    img = np.full((h, w, 3), 90, np.uint8)
    for x, y, bw, bh in boxes:
        for shift in (-w, 0):  # the part beyond the seam continues at x = 0
            x0, x1 = max(0, int(x + shift)), min(w, int(x + shift + bw))
            if x1 > x0:
                img[y : y + bh, x0:x1] = (0, 0, 255)
    return img


def red_detector(cfg: ApplianceConfig) -> SectionedDetector | CoverageDetector:
    """The config's detection (the band's sections, and coverage's views beyond "band") on the red stand-in, one thread."""
    backend = RedBlobBackend()
    band = SectionedDetector(backend, cfg.detection, cfg.detector, "sequential", 1)
    return (
        band if cfg.detection.coverage == "band" else CoverageDetector(band, backend, cfg.detection, 1, person_rules(cfg), zoom_check(cfg))
    )


def overhead_pipeline(coverage: str = "below", chart_beyond_deg: float = 50.0, per_call: int = 0, **detection) -> Pipeline:
    """A static camera at 15 fps tracking with the red stand-in, no re-id: the overhead scene's tests and tools
    (``detection``: more of the detection settings)."""
    cfg = with_overrides(
        ApplianceConfig(),
        detection={"coverage": coverage, **detection, "schedule": {"tiles_per_call": per_call}},
        tracker={"chart_beyond_deg": chart_beyond_deg},
        ego={"enabled": False},
        reid={"enabled": False},
    )
    pipe = Pipeline(cfg, detector=red_detector(cfg), embedder=None, fps=15.0)
    # the real model's cost per tile here (about 12 ms), not the stand-in's: the tile count does not hang on the machine
    pipe.call_cost_s = lambda tiles, times: 0.012 * len(tiles)
    return pipe
