"""A camera mounted upside down or tilted: its frames turned upright on the sphere before anything else sees them."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from ..config import MountConfig
from ..rotation import EquirectRotator, ypr_to_matrix
from .frames import Frame, FrameSource

#: roll 180 deg: a camera hung upside down (under a drone, from a ceiling)
INVERTED = ypr_to_matrix(0.0, 0.0, 180.0)


def mount_matrix(mount: MountConfig) -> np.ndarray | None:
    """The camera's orientation in the robot's frame (3, 3; camera-to-robot), None when it is upright."""
    if mount.is_upright:
        return None
    tilt = ypr_to_matrix(mount.yaw_deg, mount.pitch_deg, mount.roll_deg)
    return tilt @ INVERTED if mount.orientation == "inverted" else tilt


class MountedSource:
    """Wraps a source: each equirect frame is re-rendered as an upright camera would see it (one remap, cached maps)."""

    def __init__(self, source: FrameSource, orientation: np.ndarray):
        self.source = source
        # a frame shows world direction w at v = C^T w; the rotator's J(d) = I(R^T d) with R = C gives J(w) = I(C^T w)
        self.orientation = np.asarray(orientation, dtype=np.float64)
        self._rotator = EquirectRotator(cache_size=2)
        self.fps = source.fps
        self.path = source.path

    @property
    def skipped(self) -> int:
        return self.source.skipped

    def close(self) -> None:
        self.source.close()

    def upright(self, image: np.ndarray) -> np.ndarray:
        return self._rotator.apply(image, self.orientation)

    def __iter__(self) -> Iterator[Frame]:
        for f in self.source:
            yield Frame(f.index, f.timestamp, self.upright(f.image))
