"""Which frames continue one another, and the live tracks that go on across them: a run is a continuous stretch of
input, which a loop, a long gap or a new frame size ends; each run has a fresh tracker, its ids going on from the last."""

from __future__ import annotations

from ..config import TrackerConfig
from ..tracking import Tracker
from .trackers import build_tracker


class RunContinuity:
    """The live tracks and the frames' timing for one stream: ``tracker`` (None before the first frame) for frames of
    ``size``; ``frame_interval`` (seconds between processed frames, smoothed, from their timestamps); ``clock``
    (seconds of frame time since the first frame, never going back: the scheduler's clock); ``run`` (from 1)."""

    def __init__(self, tracker_cfg: TrackerConfig, fps: float | None):
        self.tracker_cfg = tracker_cfg
        self.tracker: Tracker | None = None
        self.size: tuple[int, int] | None = None
        # fps 0 or None, a source that does not say: 1/30 until the timestamps tell
        self.frame_interval = 1.0 / (fps or 30.0)
        self.clock = 0.0
        self.run = 1
        self._last_timestamp: float | None = None
        self._interval_measured = False

    def discontinuity(self, size: tuple[int, int], timestamp: float) -> str:
        """Why the frame of ``size`` at ``timestamp`` cannot continue the previous one ("" when it can): its time went
        back (a file that starts over, a clock step), more than ``tracker.max_age`` frames' time passed (a camera
        back after an absence longer than any track survives), or its size changed."""
        if self.tracker is None or self._last_timestamp is None:
            return ""
        if self.size is not None and size != self.size:
            return f"the frame size changed from {self.size[0]}x{self.size[1]} to {size[0]}x{size[1]}"
        dt = timestamp - self._last_timestamp
        if dt < 0.0:
            return "the input went back in time (a file that starts over)"
        gap = self.tracker_cfg.max_age * self.frame_interval
        if dt > gap and self._interval_measured:  # a slow source's first interval is its rate, not a gap
            return f"{dt:.1f} s without frames (tracks survive {gap:.1f} s)"
        return ""

    def tracker_for(self, size: tuple[int, int]) -> tuple[Tracker, bool]:
        """The tracker for a frame of ``size``, and whether it was made for it (the first frame, or a new size)."""
        if self.tracker is None or self.size != size:
            first_id = self.tracker.next_id if self.tracker is not None else 1
            self.size = size
            width = float(size[0]) if self.tracker_cfg.cylinder else None
            self.tracker = build_tracker(self.tracker_cfg, width, float(size[1]), first_id)
            return self.tracker, True
        return self.tracker, False

    def next_run(self) -> None:
        """Begin a new run: a fresh tracker (ids go on from the last run's, so an id never names two people), and the
        next frame's time measured from nothing."""
        if self.tracker is not None:
            self.tracker = build_tracker(
                self.tracker_cfg, self.tracker.width, self.size[1] if self.size else None, first_id=self.tracker.next_id
            )
        self._last_timestamp = None
        self.run += 1

    def advance(self, timestamp: float) -> float:
        """Take the frame at ``timestamp``: the clock moves on, and the interval is the seconds since the previous
        processed frame, smoothed (what turns per-step velocities into rates)."""
        if self._last_timestamp is not None:
            dt = timestamp - self._last_timestamp
            if 0.0 < dt < 10.0:  # a file that starts over, or a clock step, says nothing about the rate
                self.frame_interval = dt if not self._interval_measured else self.frame_interval + 0.2 * (dt - self.frame_interval)
                self._interval_measured = True
                self.clock += dt
            else:
                self.clock += self.frame_interval
        self._last_timestamp = timestamp
        return self.frame_interval
