"""Person detection on equirectangular frames (the paper's Sections III-A and III-B).

* SectionedDetector (proposed): crop the band between two pitches, resize it,
  cut overlapping sections that wrap around the seam, detect in all of them at
  once (batched, threaded or sequential), keep only boxes whose center lies in
  the middle part of their section, map them back to the input frame and merge
  across sections with NMS on the cylinder.
* BandDetector (baseline): one detection on the whole band.
* vision.factory's build_detector picks the one the config asks for, or the
  motion fallback (vision.motion) when no model file is found.

All return ``Detections`` in input-frame pixels, x wrapped into [0, W).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from .. import geometry
from ..config import DetectionConfig, DetectorConfig
from ..rotation import vectors_to_pixels
from .backends import DetectorBackend
from .detections import Detections, StageTimes, finish_boxes
from .schedule import covered_by_subset, kept_by_subset, section_in_layout

PAD_VALUE = 114  # YOLOX's letterbox fill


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
    sections: tuple[geometry.Section, ...]  # in input-frame pixels: their middle parts decide which boxes are kept


def band_sections(dc: DetectionConfig, width: int, height: int) -> list[geometry.Section]:
    """The configured sections of a ``width`` x ``height`` frame (``geometry.section_layout``), in input-frame pixels."""
    return geometry.section_layout(
        width,
        height,
        dc.band.pitch_top,
        dc.band.pitch_bottom,
        dc.band.resize_width,
        dc.band.sections,
        dc.band.section_width,
        dc.band.section_stride,
        dc.band.keep_fraction,
    )


class BandTiles:
    """``TileSelecting``'s sources for a detector whose sources are the band's sections (``sections_for``)."""

    def sections_for(self, width: int, height: int) -> Sequence[geometry.Section]:
        raise NotImplementedError

    def tile_count(self, width: int, height: int) -> int:
        return len(self.sections_for(width, height))

    def tiles_of(self, directions: np.ndarray, width: int, height: int) -> np.ndarray:
        x = vectors_to_pixels(np.asarray(directions, dtype=np.float64).reshape(-1, 3), width, height)[0]
        sections = self.sections_for(width, height)
        return np.array([section_in_layout(float(v), sections, width) for v in x], dtype=np.int64)

    def footprint_of(self, directions: np.ndarray, chosen: Sequence[int], width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        x = vectors_to_pixels(np.asarray(directions, dtype=np.float64).reshape(-1, 3), width, height)[0]
        return covered_by_subset(x, self.sections_for(width, height), chosen, float(width))


class SectionedDetector(BandTiles):
    """The proposed multi-section detector."""

    mode = "proposed"
    is_fallback = False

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

    @property
    def tiles_per_frame(self) -> int:
        return self.cfg.band.sections

    @property
    def description(self) -> str:
        return f"{self.backend.name} {self.mode}{_runs_on(self.backend)}"

    def close(self) -> None:
        if self._pool:
            self._pool.shutdown(wait=False)

    def layout_for(self, width: int, height: int) -> _Letterbox:
        """The sections of geometry.section_layout (what --draw shows), in model-input pixels."""
        c = self.cfg
        sections = band_sections(c, width, height)
        if self.backend.fixed_input_size:
            in_w, in_h = self.backend.fixed_input_size
        else:
            in_w, in_h = self.detector_cfg.input_width, self.detector_cfg.input_height
        # One resize straight from the input band to the size the sections are fed at:
        # the same pixels as the paper's 2880x720 resize followed by a letterbox per section.
        scale = min(in_w / c.band.section_width, in_h / c.band.resize_height)
        band_w = int(round(c.band.resize_width * scale))
        band_h = min(in_h, int(round(c.band.resize_height * scale)))
        sec_w = min(in_w, int(round(c.band.section_width * scale)))
        r = band_w / width  # input pixels -> resized-band pixels
        starts = tuple(int(round(sec.x0 * r)) % band_w for sec in sections)
        first = sections[0]
        return _Letterbox(
            (width, height), first.y0, first.y0 + first.height, (band_w, band_h), starts, (sec_w, band_h), (in_w, in_h), tuple(sections)
        )

    def preprocess(self, frame: np.ndarray) -> np.ndarray:
        """(sections, in_h, in_w, 3) uint8: every section letterboxed into the model's input."""
        h, w = frame.shape[:2]
        if self._layout is None or self._layout.frame_size != (w, h):
            self._layout = self.layout_for(w, h)
            in_w, in_h = self._layout.input_size
            self._batch = np.full((self.cfg.band.sections, in_h, in_w, 3), PAD_VALUE, dtype=np.uint8)
        lay, batch = self._layout, self._batch
        assert batch is not None
        band = cv2.resize(frame[lay.y0 : lay.y1], lay.band_size, interpolation=cv2.INTER_LINEAR)
        sec_w, sec_h = lay.section_size
        band = np.concatenate([band, band[:, :sec_w]], axis=1)  # wrap around the seam
        for k, x in enumerate(lay.starts):
            batch[k, :sec_h, :sec_w] = band[:, x : x + sec_w]
        return batch

    def sections_for(self, width: int, height: int) -> tuple[geometry.Section, ...]:
        """The sections of a ``width`` x ``height`` frame, in input-frame pixels (what ``detect``'s ``tiles`` index)."""
        return self.layout_for(width, height).sections

    def _infer(self, batch: np.ndarray) -> list[np.ndarray]:
        if self.strategy == "batch":
            return self.backend.infer(batch, self.threads)
        if self.strategy == "sequential" or self._pool is None:
            return [self.backend.infer(batch[k : k + 1], self.threads)[0] for k in range(len(batch))]
        # threads: one single-threaded run per section, as many at once as there are cores
        futures = [self._pool.submit(self.backend.infer, batch[k : k + 1], 1) for k in range(len(batch))]
        return [f.result()[0] for f in futures]

    def postprocess(self, per_section: list[np.ndarray], subset: Sequence[int] | None = None) -> Detections:
        """Boxes (K, 5) per section in model-input pixels -> kept boxes in input-frame pixels, merged.

        ``subset``: the sections ``per_section`` holds, in that order (default: all); a call on some
        of them keeps what ``schedule.kept_by_subset`` says.
        """
        lay = self._layout
        assert lay is not None, "postprocess follows preprocess"
        w, h = lay.frame_size
        ax = lay.band_size[0] / w
        ay = lay.band_size[1] / (lay.y1 - lay.y0)
        partial = subset is not None and len(subset) < len(lay.sections)
        order = list(range(len(per_section))) if subset is None else list(subset)
        boxes, scores, secs = [], [], []
        for k, det in zip(order, per_section):
            if len(det) == 0:
                continue
            b = np.empty((len(det), 4))
            b[:, 0] = np.mod((det[:, 0] + lay.starts[k]) / ax, w)
            b[:, 1] = det[:, 1] / ay + lay.y0
            b[:, 2] = det[:, 2] / ax
            b[:, 3] = det[:, 3] / ay
            centers = np.mod(b[:, 0] + b[:, 2] / 2, w)
            if partial:
                keep = kept_by_subset(centers, np.full(len(b), k), lay.sections, order, w)
            else:
                keep = geometry.in_keep_zone(centers, lay.sections[k], w)
            if not keep.any():
                continue
            boxes.append(b[keep])
            scores.append(det[keep, 4])
            secs.append(np.full(int(keep.sum()), k))
        if not boxes:
            return Detections.empty()
        return finish_boxes(
            np.concatenate(boxes),
            np.concatenate(scores),
            np.concatenate(secs),
            w,
            h,
            self.cfg.band.merge_iou,
            self.detector_cfg.min_box_height,
        )

    def detect(self, frame: np.ndarray, tiles: Sequence[int] | None = None) -> Detections:
        """Persons in ``frame``; ``tiles``: only those sections (its tiles: indices into ``sections_for``), default all."""
        t0 = time.perf_counter()
        batch = self.preprocess(frame)
        if tiles is not None:
            tiles = sorted(set(int(k) for k in tiles))
            if not tiles or not all(0 <= k < len(batch) for k in tiles):
                raise ValueError(f"tiles {tiles}: indices must be among the {len(batch)} sections")
            batch = batch[tiles] if len(tiles) < len(batch) else batch
        t1 = time.perf_counter()
        raw = self._infer(batch)
        t2 = time.perf_counter()
        dets = self.postprocess(raw, tiles)
        t3 = time.perf_counter()
        self.timing = StageTimes((t1 - t0) * 1e3, (t2 - t1) * 1e3, (t3 - t2) * 1e3)
        return dets


class BandDetector:
    """The paper's baseline: the whole band letterboxed into one detector input.

    A plain image: boxes are clipped at the left and right edges, nothing wraps.
    """

    mode = "baseline"
    is_fallback = False
    tiles_per_frame = 1

    def __init__(self, backend: DetectorBackend, detection: DetectionConfig, detector: DetectorConfig, threads: int):
        self.backend = backend
        self.cfg = detection
        self.detector_cfg = detector
        self.threads = max(1, threads)
        self.timing = StageTimes()

    def detect(self, frame: np.ndarray) -> Detections:
        t0 = time.perf_counter()
        h, w = frame.shape[:2]
        y0, y1 = geometry.band_rows(self.cfg.band.pitch_top, self.cfg.band.pitch_bottom, h)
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
            out = finish_boxes(
                b, det[:, 4].copy(), np.full(len(det), -1), w, h, self.cfg.band.merge_iou, self.detector_cfg.min_box_height, cylinder=False
            )
        else:
            out = Detections.empty()
        self.timing = StageTimes((t1 - t0) * 1e3, (t2 - t1) * 1e3, (time.perf_counter() - t2) * 1e3)
        return out

    @property
    def description(self) -> str:
        return f"{self.backend.name} {self.mode}{_runs_on(self.backend)}"

    def close(self) -> None:
        pass


def _runs_on(backend: DetectorBackend) -> str:
    """' on openvino (bf16)' and the like where inference is not on the CPU provider; '' where it is."""
    provider = backend.provider
    if provider == "cpu":
        return ""
    precision = getattr(backend, "precision", "auto")
    return f" on {provider}" + (f" ({precision})" if provider == "openvino" and precision != "auto" else "")


def resolve_strategy(parallel: str) -> str:
    # Measured with `appliance bench detect` on the 2-core reference machine (docs/benchmarks.md):
    # batch and threads are close; threads won by a small margin.
    return "threads" if parallel == "auto" else parallel
