"""``[[zones]]`` and ``[[tripwires]]``: places fixed in the world or on the camera, and their events."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from .base import Table, check_name, check_range


class ZoneConfig(Table):
    """A zone: a sector of the sphere (yaw_deg, optionally pitch_deg) or a polygon on the floor (polygon_m). A person is in
    a sector by the direction of their feet (the box's bottom centre) and in a polygon by where they stand."""

    name: str = Field(
        description="The zone's name: letters, digits, '_' and '-' only (it is part of MQTT topics), unique among zones and tripwires."
    )
    yaw_deg: tuple[float, float] | None = Field(
        None,
        description="A sector: [from, to] degrees, clockwise (yaw grows to the right); may wrap past +-180 (e.g. [170, -170]).",
    )
    pitch_deg: tuple[float, float] | None = Field(
        None, description="With yaw_deg: [low, high] degrees, by the feet's direction; default: every pitch."
    )
    polygon_m: list[tuple[float, float]] | None = Field(
        None, description="A floor polygon instead: its corners [x, y] in metres (x forward at yaw 0, y left); needs mount.height_m."
    )
    frame: Literal["world", "camera"] = Field(
        "world", description='"world" (held still in the world while the camera turns) or "camera" (still in the picture).'
    )
    inertia: int = Field(
        3,
        ge=1,
        le=1000,
        description=(
            "Frames a person must be inside (or outside) before they count as entered (or left): a box's jitter on the "
            "edge is not an event."
        ),
    )
    loiter_s: float = Field(
        0.0, ge=0.0, le=86400.0, description="A loiter event once a person has stayed this many seconds inside (0: none)."
    )

    @model_validator(mode="after")
    def _check(self):
        check_name(self.name)
        if (self.yaw_deg is None) == (self.polygon_m is None):
            raise ValueError(f"zone {self.name!r}: give either yaw_deg (a sector) or polygon_m (a floor polygon)")
        if self.pitch_deg is not None and self.yaw_deg is None:
            raise ValueError(f"zone {self.name!r}: pitch_deg goes with yaw_deg")
        check_range(self.yaw_deg, -360.0, 360.0, "yaw_deg")
        check_range(self.pitch_deg, -90.0, 90.0, "pitch_deg")
        if self.pitch_deg is not None and self.pitch_deg[0] >= self.pitch_deg[1]:
            raise ValueError(f"zone {self.name!r}: pitch_deg is [low, high]")
        if self.polygon_m is not None and len(self.polygon_m) < 3:
            raise ValueError(f"zone {self.name!r}: polygon_m needs at least 3 corners")
        return self


class TripwireConfig(Table):
    """A tripwire: a line people cross, a segment on the floor (from_m -> to_m) or a bearing (yaw_deg, a ray from the
    camera)."""

    name: str = Field(
        description="The tripwire's name: letters, digits, '_' and '-' only (it is part of MQTT topics), unique among zones and tripwires."
    )
    from_m: tuple[float, float] | None = Field(
        None, description="A floor segment's start [x, y], metres (as a zone's polygon_m); needs mount.height_m."
    )
    to_m: tuple[float, float] | None = Field(None, description="The floor segment's end [x, y], metres.")
    yaw_deg: float | None = Field(None, ge=-360.0, le=360.0, description="A bearing instead, degrees: a ray from the camera.")
    frame: Literal["world", "camera"] = Field(
        "world", description='"world" (held still in the world while the camera turns) or "camera" (still in the picture).'
    )
    direction: Literal["both", "left_to_right", "right_to_left"] = Field(
        "both",
        description=(
            'Which crossings count, looking along the line (from from_m to to_m, or outward along the bearing): "both", '
            '"left_to_right" or "right_to_left". On a bearing, left to right is yaw growing.'
        ),
    )
    inertia: int = Field(3, ge=1, le=1000, description="Frames a person must stay on the new side before the crossing counts.")

    @model_validator(mode="after")
    def _check(self):
        check_name(self.name)
        segment = self.from_m is not None or self.to_m is not None
        if segment == (self.yaw_deg is not None):
            raise ValueError(f"tripwire {self.name!r}: give either from_m and to_m (a floor segment) or yaw_deg (a bearing)")
        if segment and (self.from_m is None or self.to_m is None or self.from_m == self.to_m):
            raise ValueError(f"tripwire {self.name!r}: from_m and to_m are two different points")
        return self
