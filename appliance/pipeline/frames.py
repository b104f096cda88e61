"""What one frame's tracking takes and gives: the tracker's inputs, the stages' times, the tracked frame, and the
detection worker's jobs and results (``Pipeline.track`` / ``run_detection`` / ``apply_detection``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..tracking import Footprint, Tracker
from ..vision.detections import Detections
from .ego import EgoMotion
from .reports import TrackReport


@dataclass
class FrameTimes:
    detect_ms: float = 0.0
    reid_ms: float = 0.0
    track_ms: float = 0.0
    crops: int = 0  # re-id crops embedded this frame

    @property
    def total_ms(self) -> float:
        return self.detect_ms + self.reid_ms + self.track_ms


@dataclass
class TrackerInputs:
    """What one tracker update was given, the stages before it done: enough to make the same update again.

    ``detections``: the boxes after the privacy and pitch filters (M of them);
    ``features``: (M, D) float32 re-id embeddings, NaN rows where none was
    made (None: no embedder, or no detection); ``footprint``: the part of the
    panorama a partial detection looked at (None: all of it).
    """

    detections: Detections
    features: np.ndarray | None = None
    footprint: Footprint | None = None


@dataclass
class TrackedFrame:
    index: int
    timestamp: float
    size: tuple[int, int]
    tracks: list[TrackReport]
    detections: Detections
    times: FrameTimes = field(default_factory=FrameTimes)
    detected: bool = True
    ego: EgoMotion = field(default_factory=EgoMotion)
    #: the continuous stretch of input this frame belongs to (from 1); a new one begins at a discontinuity
    run: int = 1
    #: why a new run began at this frame ("" when it did not)
    new_run: str = ""
    #: the camera's position in the world (x forward, y left, metres): pushed, else the origin
    position: tuple[float, float] = (0.0, 0.0)
    #: the tracker update applied at this frame (a recording keeps it to replay), made on frame ``inputs_frame``:
    #: this one inline, an earlier one for a detection job's result
    inputs: TrackerInputs | None = None
    inputs_frame: int | None = None
    #: a detection job was started at this frame (``track`` with ``start_detection``)
    job_started: bool = False


@dataclass
class DetectionJob:
    """One frame handed to the detection worker, with a copy of the tracks as they were at that frame.

    ``tracker`` was copied after the camera's rotation was applied and before
    the frame's Kalman prediction: what an on-time update would have started from.
    """

    index: int
    timestamp: float
    image: np.ndarray
    tracker: Tracker
    #: the tiles to detect (the scheduler's plan); None: all, no scheduler
    tiles: tuple[int, ...] | None = None
    run: int = 1  # the pipeline's run when the job was made: a result from an earlier run has nothing to apply to
    #: the camera's world orientation at the frame (3, 3): where its privacy sectors with ignore = true lie
    orientation: np.ndarray | None = None
    #: the pipeline's clock at the frame (seconds): the time its update is made at; None: the tracker's frame count
    clock: float | None = None


@dataclass
class DetectionResult:
    """A job done: the copied tracker, predicted and updated with its frame's detections."""

    index: int
    tracker: Tracker
    detections: Detections
    times: FrameTimes
    tiles: tuple[int, ...] | None = None
    run: int = 1
    inputs: TrackerInputs | None = None
