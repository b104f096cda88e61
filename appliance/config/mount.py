"""``[mount]``: how the camera is mounted: upright or inverted, its tilt and its height above the floor."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import Table


class MountConfig(Table):
    """How the camera is mounted. Frames are turned upright before anything else sees them, so that people stand upright
    in the band; yaw_deg, pitch_deg and roll_deg add a tilt on top, e.g. a leaning mast: the camera's orientation in the
    robot's frame."""

    orientation: Literal["upright", "inverted"] = Field(
        "upright", description='"upright", or "inverted" (hung upside down: under a drone or from a ceiling).'
    )
    yaw_deg: float = Field(0.0, ge=-180.0, le=180.0, description="The tilt's yaw, degrees.")
    pitch_deg: float = Field(0.0, ge=-90.0, le=90.0, description="The tilt's pitch, degrees.")
    roll_deg: float = Field(0.0, ge=-180.0, le=180.0, description="The tilt's roll, degrees.")
    height_m: float = Field(
        0.0,
        ge=0.0,
        le=500.0,
        description=(
            "The lens centre's height above the floor, metres (a robot 1.0, a table 0.8, a mast 4): with it each track says "
            "where the person stands (its ground). 0 = unknown: no positions, no floor zones."
        ),
    )

    @property
    def is_upright(self) -> bool:
        return self.orientation == "upright" and self.yaw_deg == self.pitch_deg == self.roll_deg == 0.0
