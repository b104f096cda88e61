"""The camera's orientation from outside the images, for each frame at its capture time.

The flight controller's attitude (``[mavlink]``) while its stream is fresh, else a
heading pushed to POST /ego or taken from ROS 2 while it is fresh; with neither, the
pipeline's image estimate serves.
"""

from __future__ import annotations

import threading
from typing import TypedDict

import numpy as np

from ..config import MavlinkConfig
from .heading import ExternalHeading
from .mavlink import MavlinkListener, MavlinkStats


class OrientationFields(TypedDict):
    """The external orientation's fields of ``stats.ServiceStats`` (the MAVLink figures flattened by ``as_dict``)."""

    attitude_source: str | None
    mavlink: MavlinkStats | None  # None: [mavlink] is off


class ExternalOrientation:
    """The MAVLink listener (None with ``[mavlink]`` off) ahead of the pushed ``heading``."""

    def __init__(self, cfg: MavlinkConfig, heading: ExternalHeading, stop: threading.Event):
        self.heading = heading
        self.mavlink = MavlinkListener(cfg, stop) if cfg.enabled else None
        self.source: str | None = None  # where the last frame's came from: mavlink, pushed, None (the image's)

    def start(self) -> None:
        if self.mavlink is not None:
            self.mavlink.start()

    def join(self, timeout: float) -> None:
        if self.mavlink is not None:
            self.mavlink.join(timeout)

    def at(self, captured_at: float, wall: float) -> np.ndarray | None:
        """The orientation (3, 3) at a frame's capture time (wall clock), ``wall`` the time now; None: the estimate."""
        if self.mavlink is not None:
            found = self.mavlink.orientation_at(captured_at, wall)
            if found is not None:
                self.source = "mavlink"
                return found
        found = self.heading.at(captured_at, wall)
        self.source = None if found is None else "pushed"
        return found

    def state(self, wall: float) -> str:
        """/health's ``attitude``: ok (the MAVLink stream is fresh), stale (it is not: the image estimate serves), off."""
        return "off" if self.mavlink is None else self.mavlink.state(wall)

    def stats_fields(self, wall: float) -> OrientationFields:
        return OrientationFields(attitude_source=self.source, mavlink=self.mavlink.stats(wall) if self.mavlink is not None else None)
