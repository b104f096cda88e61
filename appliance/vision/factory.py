"""build_detector: the detector the config asks for.

SectionedDetector or BandDetector (vision.detect), with CoverageDetector (vision.coverage) around the
former when the config looks beyond the band, or the motion fallback (vision.motion) when no model
file is found. It sits above detect and coverage so that neither has to import the other's user.
"""

from __future__ import annotations

from ..config import ApplianceConfig
from ..resources import optional_model
from .backends import ULTRALYTICS_EXPECTED, YOLOX_EXPECTED, load_backend
from .coverage import CoverageDetector
from .detect import BandDetector, SectionedDetector, resolve_strategy
from .detections import Detector
from .motion import MotionDetector
from .plausibility import PlausibilityRules
from .sessions import available_cores
from .verify import ZoomCheck


def build_detector(cfg: ApplianceConfig, mode: str | None = None) -> Detector:
    """The detector the config asks for; the motion fallback (with a warning) when no model file exists."""
    mode = mode or cfg.detection.mode
    dc = cfg.detector
    threads = dc.threads or available_cores()
    if dc.backend == "motion":
        return MotionDetector(cfg.detection)
    expected = ULTRALYTICS_EXPECTED if dc.backend == "ultralytics" else YOLOX_EXPECTED
    path = optional_model(
        dc.model, cfg.models_dir, f"detector model ({expected})", "FALLING BACK to the motion detector, which only sees moving people"
    )
    if path is None:
        return MotionDetector(cfg.detection)
    backend = load_backend(dc.backend, path, dc.person_class, dc.score_threshold, dc.nms_iou, dc.provider, dc.precision)
    if mode == "baseline":
        return BandDetector(backend, cfg.detection, dc, threads)
    band = SectionedDetector(backend, cfg.detection, dc, resolve_strategy(cfg.detection.schedule.parallel), threads)
    if cfg.detection.coverage == "band":
        return band
    return CoverageDetector(band, backend, cfg.detection, threads, person_rules(cfg), zoom_check(cfg))


def person_rules(cfg: ApplianceConfig) -> PlausibilityRules | None:
    """The rules a view's box must pass to be a person (``detection.rules.enabled``), judged in the detector's frame
    (``max_pitch_deg`` is the pipeline's: it needs the camera's orientation)."""
    dc = cfg.detection
    if not dc.rules.enabled:
        return None
    return PlausibilityRules(mount_height_m=cfg.mount.height_m or None, view_min_score=dc.rules.min_score)


def zoom_check(cfg: ApplianceConfig) -> ZoomCheck | None:
    """The second look at a view's small boxes (``detection.zoom.below_deg``, with ``person_rules``); None: none."""
    dc = cfg.detection
    if not dc.rules.enabled or dc.zoom.below_deg <= 0.0:
        return None
    return ZoomCheck(below_deg=dc.zoom.below_deg, fill=dc.zoom.fill, size=dc.zoom.size, min_score=dc.zoom.min_score)
