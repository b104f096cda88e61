"""What a detector gives (``Detections``) and what the pipeline and the service need of a detector."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from .. import geometry
from ..charts import SphereBoxes


@dataclass
class Detections:
    """Person boxes of one frame: ``boxes`` (N, 4) x, y, w, h with x in [0, W); ``scores`` (N,)."""

    boxes: np.ndarray
    scores: np.ndarray
    #: the tile each box came from (N,): a band section, then the views (-1 for whole-band detectors)
    tiles: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    #: the same boxes on the sphere, where the detector saw them in perspective views (their centre and
    #: angular size there); None: read them off the panorama boxes (``SphereBoxes.from_panorama``)
    sphere: SphereBoxes | None = None

    @classmethod
    def empty(cls) -> Detections:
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


class Detector(Protocol):
    """A person detector for equirectangular frames."""

    #: "proposed" (sections), "baseline" (the whole band) or "motion" (the fallback)
    mode: str
    #: the last frame's stage times
    timing: StageTimes

    @property
    def tiles_per_frame(self) -> int:
        """Detector inputs per frame: what one detection costs, as /stats reports it."""

    @property
    def is_fallback(self) -> bool:
        """True for the motion detector that runs when no model file was found."""

    @property
    def description(self) -> str:
        """One line for /health: backend and mode."""

    def detect(self, frame: np.ndarray) -> Detections: ...

    def close(self) -> None: ...


@runtime_checkable
class TileSelecting(Protocol):
    """A detector that can look at some of its tiles only per call: the band's sections (the sectioned detector),
    then its perspective views (the coverage detector), numbered as ``Detections.tiles`` numbers them."""

    def tile_count(self, width: int, height: int) -> int:
        """How many sources a ``width`` x ``height`` frame has."""

    def tiles_of(self, directions: np.ndarray, width: int, height: int) -> np.ndarray:
        """(N,) int: the source that keeps a box centred at each direction (N, 3) (the one to detect for a track there)."""

    def footprint_of(self, directions: np.ndarray, chosen: Sequence[int], width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """What a call on ``chosen`` covers, per direction (N, 3): (seen, kept), each (N,) bool, ``kept`` within ``seen``
        (``tracking.Footprint``: a track seen may be matched, one kept and not found is missed)."""

    def detect(self, frame: np.ndarray, tiles: Sequence[int] | None = None) -> Detections: ...


def finish_boxes(
    boxes: np.ndarray,
    scores: np.ndarray,
    tiles: np.ndarray,
    width: int,
    height: int,
    merge_iou: float,
    min_height: float,
    cylinder: bool = True,
    sphere: SphereBoxes | None = None,
) -> Detections:
    """Boxes (N, 4) in frame pixels -> Detections: clipped to the frame, tiny ones dropped, duplicates merged by NMS
    (``sphere``, the same boxes on the sphere, follows them)."""
    boxes = geometry.clip_boxes(boxes, width, height, cylinder)
    ok = (boxes[:, 3] >= min_height) & (boxes[:, 2] > 0)
    boxes, scores, tiles = boxes[ok], scores[ok], tiles[ok]
    keep = geometry.nms_cylinder(boxes, scores, merge_iou, width if cylinder else None)
    kept_sphere = None if sphere is None else sphere.take(np.flatnonzero(ok)[keep])
    return Detections(boxes[keep], scores[keep], tiles[keep], kept_sphere)
