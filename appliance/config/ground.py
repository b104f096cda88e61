"""``[ground]``: people's positions on the floor, from the mount's height and their boxes."""

from __future__ import annotations

from pydantic import Field

from .base import Table


class GroundConfig(Table):
    """Where people stand (mount.height_m set): from the feet, or the head where the feet are hidden."""

    person_height_m: float = Field(
        1.7, gt=0.3, le=3.0, description="A person's nominal height, metres (adults), for the distance from the top of the head."
    )
    person_height_std_m: float = Field(0.12, ge=0.01, le=1.0, description="The spread of people's heights, metres.")
    person_radius_m: float = Field(
        0.15,
        ge=0.0,
        le=1.0,
        description="Half a person's depth, metres: the box's lowest point is the near edge of the feet, not their middle.",
    )
    edge_std_deg: float = Field(
        0.6,
        gt=0.0,
        le=10.0,
        description=(
            "The angular noise of a box edge, degrees (the detector's, after the tracker's smoothing): what each position's "
            "uncertainty_m is computed from."
        ),
    )
    max_distance_m: float = Field(
        30.0,
        gt=0.0,
        le=1000.0,
        description=(
            "No position beyond this distance, metres: toward the horizon a foot point says little (the error grows with "
            "the distance's square)."
        ),
    )
    accel_std: float = Field(
        2.0, gt=0.0, le=50.0, description="How hard a person may accelerate (m/s^2): the floor filter's process noise."
    )
