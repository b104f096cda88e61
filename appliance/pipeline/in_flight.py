"""The detection job in flight and the camera rotations since its frame: what carries its late result up to now."""

from __future__ import annotations

import numpy as np

from ..tracking import Tracker
from .frames import DetectionResult


class DetectionInFlight:
    """One job at most: ``frame`` (its frame's index; None: none in flight) and ``rotations``, the camera rotation
    applied at each frame since (None where there was none), replayed onto its result when it comes back."""

    def __init__(self) -> None:
        self.frame: int | None = None
        self.rotations: list[np.ndarray | None] = []
        # The result catch_up made the live tracks, until the next frame's TrackedFrame says so.
        self.applied: DetectionResult | None = None

    def start(self, index: int) -> None:
        """A job for frame ``index`` is in flight: it supersedes any earlier one."""
        self.frame, self.rotations = index, []

    def forget(self) -> None:
        """No job's result is applied: it has nothing to apply to (a new run, a new frame size)."""
        self.frame, self.rotations = None, []

    def carry(self, rotation: np.ndarray | None) -> None:
        """A frame tracked on the prediction alone while a job is in flight, with the camera's ``rotation`` (None: none)."""
        if self.frame is not None:
            self.rotations.append(rotation)

    def catch_up(self, result: DetectionResult) -> tuple[Tracker, int]:
        """``result``'s tracker carried through the frames since its own: their camera rotations and predictions, as
        they were tracked on the prediction alone; and how many frames late it was. Nothing is in flight after."""
        tracker = result.tracker
        for rotation in self.rotations:
            if rotation is not None and tracker.tracks:
                tracker.rotate(rotation)
            tracker.predict(detection_follows=False)
        lag = len(self.rotations)
        self.frame, self.rotations = None, []
        self.applied = result
        return tracker, lag

    def take_applied(self) -> DetectionResult | None:
        """The result applied since the last frame (None: none), said once."""
        applied, self.applied = self.applied, None
        return applied
