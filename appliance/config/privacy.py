"""``[privacy]``: sectors blanked in every picture, and optionally left out of tracking."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from .base import TOML_EXAMPLE, Table, check_range


class PrivacySector(Table):
    """A sector: a piece of the sphere filled solid in every picture that leaves the appliance."""

    yaw_deg: tuple[float, float] = Field(description="[from, to] clockwise, degrees; may wrap past +-180.")
    pitch_deg: tuple[float, float] = Field((-90.0, 90.0), description="[low, high], degrees (default: top to bottom).")
    frame: Literal["world", "camera"] = Field(
        "world",
        description=(
            '"world" (still in the world while the camera turns, placed by the camera\'s orientation: estimated, or pushed '
            'to POST /ego) or "camera" (still in the picture).'
        ),
    )
    ignore: bool = Field(False, description="Also drop the people inside from tracking (the neighbour's window), not only their pixels.")

    @model_validator(mode="after")
    def _check(self):
        check_range(self.yaw_deg, -360.0, 360.0, "yaw_deg")
        check_range(self.pitch_deg, -90.0, 90.0, "pitch_deg")
        if self.pitch_deg[0] >= self.pitch_deg[1]:
            raise ValueError("pitch_deg is [low, high]")
        return self


_SECTORS_EXAMPLE = """\
[[privacy.sectors]]   # a neighbour's window, 30 to 75 degrees right of the heading at start
yaw_deg = [30.0, 75.0]
pitch_deg = [-10.0, 45.0]
[[privacy.sectors]]   # the robot's own body: behind and below the camera, across the seam
yaw_deg = [150.0, -150.0]
pitch_deg = [-90.0, -45.0]
frame = "camera"
ignore = true
"""


class PrivacyConfig(Table):
    """Masks burnt into every picture that leaves the appliance (/snapshot.jpg, raw too, the views, the thumbnails, both
    MJPEG streams and the command line's drawn outputs): pieces of the sphere filled solid with color, and optionally every
    tracked person pixelated. The tracks themselves are still published (a sector's ignore = true drops them too)."""

    sectors: list[PrivacySector] = Field(
        [],
        description="Pieces of the sphere filled solid with color, each a [[privacy.sectors]] table after the keys of [privacy].",
        json_schema_extra={TOML_EXAMPLE: _SECTORS_EXAMPLE},
    )
    blur_people: bool = Field(False, description="Pixelate every tracked person's box in every picture as well.")
    margin_deg: float = Field(
        2.0,
        ge=0.0,
        le=45.0,
        description="World sectors are widened by this margin plus how unsure the camera's heading is, degrees.",
    )
    max_uncertainty_deg: float = Field(
        15.0,
        gt=0.0,
        le=180.0,
        description=(
            "When the camera's heading is more unsure than this (degrees), the whole picture is filled rather than risk showing a sector."
        ),
    )
    color: tuple[Annotated[int, Field(ge=0, le=255)], Annotated[int, Field(ge=0, le=255)], Annotated[int, Field(ge=0, le=255)]] = Field(
        (0, 0, 0), description="The colour the sectors are filled with, [blue, green, red] (0-255)."
    )
