"""A heading pushed by a client (odometry, IMU): the camera's orientation, used while it is fresh.

Pushed headings are kept on a timeline (``pipeline.attitude.AttitudeTimeline``, the one the
MAVLink attitude uses): a frame gets the heading slerped at its capture time between the two
pushed around it, or the newest held, while the newest is fresh."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from ..pipeline.attitude import AttitudeTimeline
from ..rotation import ypr_to_matrix

#: pushed headings kept for interpolation
TIMELINE_SAMPLES = 64


@dataclass(frozen=True)
class PushedHeading:
    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    timestamp: float  # wall clock, seconds since the epoch
    received_at: float
    position: tuple[float, float] | None = None  # the robot's x, y in the world, metres


class ExternalHeading:
    """The latest pushed heading; ``fresh(now)`` gives its rotation matrix while it is at most ``max_age_s`` old."""

    def __init__(self, max_age_s: float):
        self.max_age_s = max_age_s
        self._lock = threading.Lock()
        self._latest: PushedHeading | None = None
        self.pushed = 0
        # held (not extrapolated) up to max_age_s beyond the pushed ones: a client pushes at its own rate, often slowly
        self._timeline = AttitudeTimeline(TIMELINE_SAMPLES, max_extrapolation_s=max_age_s, extrapolate=False)

    def push(
        self, yaw_deg: float, pitch_deg: float, roll_deg: float, timestamp: float, now: float, position: tuple[float, float] | None = None
    ) -> PushedHeading:
        heading = PushedHeading(yaw_deg, pitch_deg, roll_deg, timestamp, now, position)
        with self._lock:
            if self._latest is None or timestamp >= self._latest.timestamp:  # an older sample arriving late changes nothing
                self._latest = heading
            self._timeline.add(timestamp, ypr_to_matrix(yaw_deg, pitch_deg, roll_deg))
            self.pushed += 1
        return heading

    @property
    def latest(self) -> PushedHeading | None:
        return self._latest

    def age(self, now: float) -> float | None:
        h = self._latest
        return None if h is None else now - h.timestamp

    def fresh(self, now: float) -> np.ndarray | None:
        """The camera's orientation (3, 3, camera-to-world) from the latest heading, None when there is none or it is stale."""
        h = self._latest
        if h is None or now - h.timestamp > self.max_age_s:  # a timestamp a little ahead (clock skew) is fresh
            return None
        return ypr_to_matrix(h.yaw_deg, h.pitch_deg, h.roll_deg)

    def at(self, t: float, now: float) -> np.ndarray | None:
        """The orientation (3, 3) at a frame's capture time ``t`` (wall clock): slerped between the pushed headings
        around it, or the nearest held; None when the newest is stale at ``now`` or ``t`` lies too far from them."""
        with self._lock:
            if self.fresh(now) is None:
                return None
            found = self._timeline.at(t)
        return None if found is None else found.matrix

    def position(self) -> np.ndarray | None:
        """(2,) the robot's position in the world from the latest heading, None when it carried none."""
        h = self._latest
        return None if h is None or h.position is None else np.array(h.position, dtype=np.float64)
