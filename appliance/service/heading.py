"""A heading pushed by a client (odometry, IMU): the camera's orientation, used while it is fresh."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from ..rotation import ypr_to_matrix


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

    def push(
        self, yaw_deg: float, pitch_deg: float, roll_deg: float, timestamp: float, now: float, position: tuple[float, float] | None = None
    ) -> PushedHeading:
        heading = PushedHeading(yaw_deg, pitch_deg, roll_deg, timestamp, now, position)
        with self._lock:
            if self._latest is None or timestamp >= self._latest.timestamp:  # an older sample arriving late changes nothing
                self._latest = heading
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

    def position(self) -> np.ndarray | None:
        """(2,) the robot's position in the world from the latest heading, None when it carried none."""
        h = self._latest
        return None if h is None or h.position is None else np.array(h.position, dtype=np.float64)
