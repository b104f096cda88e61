"""Person detection on equirectangular frames (the paper's Sections III-A and III-B).

* SectionedDetector (proposed): crop the band between two pitches, resize it,
  cut overlapping sections that wrap around the seam, detect in all of them at
  once (batched, threaded or sequential), keep only boxes whose center lies in
  the middle part of their section, map them back to the input frame and merge
  across sections with NMS on the cylinder.
* BandDetector (baseline): one detection on the whole band.
* MotionDetector: background subtraction for a static camera; the fallback when
  no model file is found.

All return ``Detections`` in input-frame pixels, x wrapped into [0, W).
"""

from __future__ import annotations

import logging
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from . import geometry, models
from .backends import ULTRALYTICS_EXPECTED, YOLOX_EXPECTED, DetectorBackend, load_backend
from .config import ApplianceConfig, DetectionConfig, DetectorConfig

log = logging.getLogger(__name__)

PAD_VALUE = 114  # YOLOX's letterbox fill


@dataclass
class Detections:
    """Person boxes of one frame: ``boxes`` (N, 4) x, y, w, h with x in [0, W); ``scores`` (N,)."""

    boxes: np.ndarray
    scores: np.ndarray
    #: index of the section each box came from (-1 for whole-band detectors), (N,)
    sections: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @classmethod
    def empty(cls) -> "Detections":
        return cls(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=np.int64))

    def __len__(self) -> int:
        return len(self.scores)


@dataclass
class StageTimes:
    """Milliseconds spent on the last frame, by stage."""

    preprocess_ms: float = 0.0
    inference_ms: float = 0.0
    postprocess_ms: float = 0.0

    @property
    def total_ms(self) -> float:
        return self.preprocess_ms + self.inference_ms + self.postprocess_ms


@dataclass(frozen=True)
class _Letterbox:
    """How the (resized) band maps onto the detector's input images."""

    frame_size: tuple[int, int]
    y0: int
    y1: int
    band_size: tuple[int, int]  # (width, height) the band is resized to
    starts: tuple[int, ...]  # x of each section in the resized band
    section_size: tuple[int, int]  # (width, height) of a section in the resized band
    input_size: tuple[int, int]  # (width, height) fed to the model
    keep: tuple[float, float]  # middle part [lo, hi) of a section, in input pixels


class SectionedDetector:
    """The proposed multi-section detector."""

    mode = "proposed"

    def __init__(self, backend: DetectorBackend, detection: DetectionConfig, detector: DetectorConfig, strategy: str, threads: int):
        if strategy not in ("batch", "threads", "sequential"):
            raise ValueError(f"unknown strategy {strategy!r}")
        self.backend = backend
        self.cfg = detection
        self.detector_cfg = detector
        self.strategy = strategy
        self.threads = max(1, threads)
        self.timing = StageTimes()
        self._layout: _Letterbox | None = None
        self._batch: np.ndarray | None = None
        self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="sections") if strategy == "threads" and self.threads > 1 else None

    def close(self) -> None:
        if self._pool:
            self._pool.shutdown(wait=False)

    def layout_for(self, width: int, height: int) -> _Letterbox:
        """The sections of geometry.section_layout (what --draw shows), in model-input pixels."""
        c = self.cfg
        sections = geometry.section_layout(width, height, c.band_pitch_top, c.band_pitch_bottom, c.resize_width,
                                           c.sections, c.section_width, c.section_stride, c.keep_fraction)
        if self.backend.fixed_input_size:
            in_w, in_h = self.backend.fixed_input_size
        else:
            in_w, in_h = self.detector_cfg.input_width, self.detector_cfg.input_height
        # One resize straight from the input band to the size the sections are fed at:
        # the same pixels as the paper's 2880x720 resize followed by a letterbox per section.
        scale = min(in_w / c.section_width, in_h / c.resize_height)
        band_w = int(round(c.resize_width * scale))
        band_h = min(in_h, int(round(c.resize_height * scale)))
        sec_w = min(in_w, int(round(c.section_width * scale)))
        r = band_w / width  # input pixels -> resized-band pixels
        starts = tuple(int(round(sec.x0 * r)) % band_w for sec in sections)
        first = sections[0]
        keep = ((first.keep_x0 - first.x0) * r, (first.keep_x1 - first.x0) * r)
        return _Letterbox((width, height), first.y0, first.y0 + first.height, (band_w, band_h), starts, (sec_w, band_h), (in_w, in_h), keep)

    def preprocess(self, frame: np.ndarray) -> np.ndarray:
        """(sections, in_h, in_w, 3) uint8: every section letterboxed into the model's input."""
        h, w = frame.shape[:2]
        if self._layout is None or self._layout.frame_size != (w, h):
            self._layout = self.layout_for(w, h)
            in_w, in_h = self._layout.input_size
            self._batch = np.full((self.cfg.sections, in_h, in_w, 3), PAD_VALUE, dtype=np.uint8)
        lay = self._layout
        band = cv2.resize(frame[lay.y0 : lay.y1], lay.band_size, interpolation=cv2.INTER_LINEAR)
        sec_w, sec_h = lay.section_size
        band = np.concatenate([band, band[:, :sec_w]], axis=1)  # wrap around the seam
        for k, x in enumerate(lay.starts):
            self._batch[k, :sec_h, :sec_w] = band[:, x : x + sec_w]
        return self._batch

    def _infer(self, batch: np.ndarray) -> list[np.ndarray]:
        if self.strategy == "batch":
            return self.backend.infer(batch, self.threads)
        if self.strategy == "sequential" or self._pool is None:
            return [self.backend.infer(batch[k : k + 1], self.threads)[0] for k in range(len(batch))]
        # threads: one single-threaded run per section, as many at once as there are cores
        futures = [self._pool.submit(self.backend.infer, batch[k : k + 1], 1) for k in range(len(batch))]
        return [f.result()[0] for f in futures]

    def postprocess(self, per_section: list[np.ndarray]) -> Detections:
        lay = self._layout
        w, h = lay.frame_size
        ax = lay.band_size[0] / w
        ay = lay.band_size[1] / (lay.y1 - lay.y0)
        lo, hi = lay.keep
        boxes, scores, secs = [], [], []
        for k, det in enumerate(per_section):
            if len(det) == 0:
                continue
            cx = det[:, 0] + det[:, 2] / 2
            det = det[(cx >= lo) & (cx < hi)]
            if len(det) == 0:
                continue
            b = np.empty((len(det), 4))
            b[:, 0] = np.mod((det[:, 0] + lay.starts[k]) / ax, w)
            b[:, 1] = det[:, 1] / ay + lay.y0
            b[:, 2] = det[:, 2] / ax
            b[:, 3] = det[:, 3] / ay
            boxes.append(b)
            scores.append(det[:, 4])
            secs.append(np.full(len(det), k))
        if not boxes:
            return Detections.empty()
        return _finish(np.concatenate(boxes), np.concatenate(scores), np.concatenate(secs), w, h, self.cfg.merge_iou, self.detector_cfg.min_box_height)

    def detect(self, frame: np.ndarray) -> Detections:
        t0 = time.perf_counter()
        batch = self.preprocess(frame)
        t1 = time.perf_counter()
        raw = self._infer(batch)
        t2 = time.perf_counter()
        dets = self.postprocess(raw)
        t3 = time.perf_counter()
        self.timing = StageTimes((t1 - t0) * 1e3, (t2 - t1) * 1e3, (t3 - t2) * 1e3)
        return dets


def _finish(boxes, scores, secs, width, height, merge_iou, min_height, cylinder=True) -> Detections:
    """Clip vertically (and horizontally on a plain image), drop tiny boxes, merge duplicates with NMS."""
    y1 = np.clip(boxes[:, 1], 0, height)
    y2 = np.clip(boxes[:, 1] + boxes[:, 3], 0, height)
    boxes[:, 1], boxes[:, 3] = y1, y2 - y1
    if cylinder:
        boxes[:, 0] = np.mod(boxes[:, 0], width)
        boxes[:, 2] = np.minimum(boxes[:, 2], width)
    else:
        x1 = np.clip(boxes[:, 0], 0, width)
        x2 = np.clip(boxes[:, 0] + boxes[:, 2], 0, width)
        boxes[:, 0], boxes[:, 2] = x1, x2 - x1
    ok = (boxes[:, 3] >= min_height) & (boxes[:, 2] > 0)
    boxes, scores, secs = boxes[ok], scores[ok], secs[ok]
    keep = geometry.nms_cylinder(boxes, scores, merge_iou, width if cylinder else None)
    return Detections(boxes[keep], scores[keep], secs[keep])


class BandDetector:
    """The paper's baseline: the whole band letterboxed into one detector input.

    A plain image: boxes are clipped at the left and right edges, nothing wraps.
    """

    mode = "baseline"

    def __init__(self, backend: DetectorBackend, detection: DetectionConfig, detector: DetectorConfig, threads: int):
        self.backend = backend
        self.cfg = detection
        self.detector_cfg = detector
        self.threads = max(1, threads)
        self.timing = StageTimes()

    def detect(self, frame: np.ndarray) -> Detections:
        t0 = time.perf_counter()
        h, w = frame.shape[:2]
        y0, y1 = geometry.band_rows(self.cfg.band_pitch_top, self.cfg.band_pitch_bottom, h)
        if self.backend.fixed_input_size:
            in_w, in_h = self.backend.fixed_input_size
            scale = min(in_w / w, in_h / (y1 - y0))
        else:
            in_w = self.detector_cfg.input_width
            scale = in_w / w
            in_h = max(32, int(math.ceil((y1 - y0) * scale / 32.0)) * 32)  # only as many rows as the band needs
        bw, bh = int(round(w * scale)), int(round((y1 - y0) * scale))
        img = np.full((1, in_h, in_w, 3), PAD_VALUE, dtype=np.uint8)
        img[0, :bh, :bw] = cv2.resize(frame[y0:y1], (bw, bh), interpolation=cv2.INTER_AREA)
        t1 = time.perf_counter()
        det = self.backend.infer(img, self.threads)[0]
        t2 = time.perf_counter()
        if len(det):
            b = det[:, :4] / np.array([bw / w, bh / (y1 - y0), bw / w, bh / (y1 - y0)])
            b[:, 1] += y0
            out = _finish(b, det[:, 4].copy(), np.full(len(det), -1), w, h, self.cfg.merge_iou, self.detector_cfg.min_box_height, cylinder=False)
        else:
            out = Detections.empty()
        self.timing = StageTimes((t1 - t0) * 1e3, (t2 - t1) * 1e3, (time.perf_counter() - t2) * 1e3)
        return out

    def close(self) -> None:
        pass


class MotionDetector:
    """Moving-blob detector for a static camera (no model weights needed).

    MOG2 background subtraction on a downscaled band; blobs are boxes. Blobs that
    touch both the left and the right edge at overlapping rows are one person on
    the seam and are joined into one box.
    """

    mode = "motion"

    def __init__(self, detection: DetectionConfig, min_area_fraction: float = 0.0004, work_width: int = 640):
        self.cfg = detection
        self.work_width = work_width
        self.min_area_fraction = min_area_fraction
        self.subtractor = cv2.createBackgroundSubtractorMOG2(history=300, varThreshold=25, detectShadows=False)
        self.kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
        self.timing = StageTimes()

    def detect(self, frame: np.ndarray) -> Detections:
        t0 = time.perf_counter()
        h, w = frame.shape[:2]
        y0, y1 = geometry.band_rows(self.cfg.band_pitch_top, self.cfg.band_pitch_bottom, h)
        s = self.work_width / w
        small = cv2.resize(frame[y0:y1], (self.work_width, max(1, int(round((y1 - y0) * s)))), interpolation=cv2.INTER_AREA)
        t1 = time.perf_counter()
        mask = self.subtractor.apply(small)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self.kernel)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self.kernel, iterations=2)
        n, _, stats, _ = cv2.connectedComponentsWithStats((mask > 0).astype(np.uint8))
        t2 = time.perf_counter()
        min_area = self.min_area_fraction * mask.size * 4
        blobs = [tuple(int(v) for v in stats[i, :4]) for i in range(1, n) if stats[i, 4] >= min_area / 4 and stats[i, 3] >= 4]
        blobs = _join_seam_blobs(blobs, mask.shape[1])
        if not blobs:
            self.timing = StageTimes((t1 - t0) * 1e3, (t2 - t1) * 1e3, (time.perf_counter() - t2) * 1e3)
            return Detections.empty()
        b = np.array(blobs, dtype=np.float64) / s
        b[:, 1] += y0
        areas = b[:, 2] * b[:, 3]
        scores = np.clip(areas / (areas.max() + 1e-9), 0.3, 1.0) * 0.9
        out = _finish(b, scores, np.full(len(b), -1), w, h, 0.3, 4.0)
        self.timing = StageTimes((t1 - t0) * 1e3, (t2 - t1) * 1e3, (time.perf_counter() - t2) * 1e3)
        return out

    def close(self) -> None:
        pass


def _join_seam_blobs(blobs: list[tuple[int, int, int, int]], width: int) -> list[tuple[int, int, int, int]]:
    """Join a blob touching x = 0 with one touching x = W at overlapping rows into one wrapped box."""
    left = [b for b in blobs if b[0] == 0]
    right = [b for b in blobs if b[0] + b[2] >= width]
    joined = set()
    out = [b for b in blobs if b not in left and b not in right]
    for r in right:
        for l in left:
            if l in joined:
                continue
            if min(r[1] + r[3], l[1] + l[3]) > max(r[1], l[1]):
                top = min(r[1], l[1])
                bottom = max(r[1] + r[3], l[1] + l[3])
                out.append((r[0], top, width - r[0] + l[2], bottom - top))
                joined.update([l, r])
                break
    out += [b for b in left + right if b not in joined]
    return out


def resolve_strategy(parallel: str) -> str:
    # Measured with `appliance bench detect` on the 2-core reference machine (README):
    # batch and threads are close; threads won by a small margin.
    return "threads" if parallel == "auto" else parallel


def build_detector(cfg: ApplianceConfig, mode: str | None = None):
    """The detector the config asks for; the motion fallback (with a warning) when no model file exists."""
    mode = mode or cfg.detection.mode
    dc = cfg.detector
    threads = dc.threads or models.available_cores()
    if dc.backend == "motion":
        return MotionDetector(cfg.detection)
    path = models.find_model(dc.model, cfg.models_dir)
    if path is None:
        log.warning(
            "no detector model %r found (looked in: %s; expected %s); FALLING BACK to the motion detector, which only sees moving people",
            dc.model,
            ", ".join(str(d) for d in models.model_search_dirs(cfg.models_dir)),
            YOLOX_EXPECTED if dc.backend != "ultralytics" else ULTRALYTICS_EXPECTED,
        )
        return MotionDetector(cfg.detection)
    backend = load_backend(dc.backend, path, dc.person_class, dc.score_threshold, dc.nms_iou)
    if mode == "baseline":
        return BandDetector(backend, cfg.detection, dc, threads)
    return SectionedDetector(backend, cfg.detection, dc, resolve_strategy(cfg.detection.parallel), threads)
