"""A heading pushed by a client (odometry, IMU): the camera's orientation, used while it is fresh.

Pushed headings are kept on a timeline (``pipeline.attitude.AttitudeTimeline``, the one the
MAVLink attitude uses): a frame gets the heading slerped at its capture time between the two
pushed around it, or the newest held, while the newest is fresh.

A push that turns away from the latest accepted heading faster than ``max_rate_deg_s`` (the full
3D rotation angle between the two over their timestamps' difference) is refused and counted: a
flipped sign, a wrapped angle or another robot's frame would otherwise turn every track at once.
Once the latest accepted is more than ``max_age_s`` from the new one's timestamp the new one is
taken as it is, a fresh anchor: a robot re-localised after a gap, or one whose heading really
jumped, is followed again after at most that long."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import TypedDict

import numpy as np

from ..pipeline.attitude import AttitudeTimeline
from ..rotation import rotation_angle_deg, ypr_to_matrix

#: pushed headings kept for interpolation
TIMELINE_SAMPLES = 64
#: the shortest time a turn is taken over: two samples stamped (nearly) at once still have a finite rate, so a
#: second heading 90 deg from the first at the same instant is refused while a few degrees of jitter are not
MIN_DT_S = 0.01


class HeadingJump(ValueError):
    """A pushed heading that turns faster from the latest accepted than the limit allows; nothing was changed."""


@dataclass(frozen=True)
class PushedHeading:
    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    timestamp: float  # wall clock, seconds since the epoch
    received_at: float
    position: tuple[float, float] | None = None  # the robot's x, y in the world, metres


class HeadingFields(TypedDict):
    """The pushed heading's fields of ``stats.ServiceStats`` (each a /stats key of the same name)."""

    external_heading_age_s: float | None
    external_headings: int  # pushed so far
    external_heading_jumps_refused: int


class ExternalHeading:
    """The latest pushed heading; ``fresh(now)`` gives its rotation matrix while it is at most ``max_age_s`` old.

    ``max_rate_deg_s``: a push turning faster than this from the latest accepted is refused (``HeadingJump``) and
    counted in ``refused_jumps``; None or 0: no limit."""

    def __init__(self, max_age_s: float, max_rate_deg_s: float | None = None):
        self.max_age_s = max_age_s
        self.max_rate_deg_s = max_rate_deg_s
        self._lock = threading.Lock()
        self._latest: PushedHeading | None = None
        self._latest_matrix: np.ndarray | None = None
        self.pushed = 0
        self.refused_jumps = 0
        # held (not extrapolated) up to max_age_s beyond the pushed ones: a client pushes at its own rate, often slowly
        self._timeline = AttitudeTimeline(TIMELINE_SAMPLES, max_extrapolation_s=max_age_s, extrapolate=False)

    def push(
        self, yaw_deg: float, pitch_deg: float, roll_deg: float, timestamp: float, now: float, position: tuple[float, float] | None = None
    ) -> PushedHeading:
        """Take a heading; a ValueError (``HeadingJump`` for a turn too fast) when it is refused, nothing changed."""
        if not all(math.isfinite(v) for v in (yaw_deg, pitch_deg, roll_deg, timestamp)):
            raise ValueError("yaw, pitch, roll and timestamp must be finite numbers")
        heading = PushedHeading(yaw_deg, pitch_deg, roll_deg, timestamp, now, position)
        matrix = ypr_to_matrix(yaw_deg, pitch_deg, roll_deg)
        with self._lock:
            self._check_rate(matrix, timestamp)
            if self._latest is None or timestamp >= self._latest.timestamp:  # an older sample arriving late changes nothing
                self._latest = heading
                self._latest_matrix = matrix
            self._timeline.add(timestamp, matrix)
            self.pushed += 1
        return heading

    def _check_rate(self, matrix: np.ndarray, timestamp: float) -> None:
        latest, before = self._latest, self._latest_matrix
        if not self.max_rate_deg_s or latest is None or before is None:
            return
        dt = abs(timestamp - latest.timestamp)
        if dt > self.max_age_s:
            return  # the latest accepted is stale beside this one: a new anchor
        angle = rotation_angle_deg(before.T @ matrix)
        rate = angle / max(dt, MIN_DT_S)
        if rate > self.max_rate_deg_s:
            self.refused_jumps += 1
            raise HeadingJump(
                f"a turn of {angle:.1f} deg in {dt * 1e3:.0f} ms from the latest accepted heading ({rate:.0f} deg/s) is "
                f"faster than ego.max_rate_deg_s ({self.max_rate_deg_s:g}); refused (taken as a new heading once the "
                f"latest accepted is more than {self.max_age_s:g} s older)"
            )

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

    def stats_fields(self, now: float) -> HeadingFields:
        """The latest heading's age at wall-clock ``now``, and what was pushed and refused so far."""
        return HeadingFields(
            external_heading_age_s=self.age(now), external_headings=self.pushed, external_heading_jumps_refused=self.refused_jumps
        )
