"""``[ego]``: the camera's own rotation, estimated from the frames or pushed by the platform."""

from __future__ import annotations

from pydantic import Field

from .base import Table


class EgoConfig(Table):
    """The camera's own rotation between frames (a robot or drone that turns), and tracking through it."""

    enabled: bool = Field(
        True,
        description=(
            "Carry every track through the camera's rotation before association, so that the Kalman filter models people's "
            "own motion; false is the static-camera baseline."
        ),
    )
    estimate: bool = Field(
        True,
        description=(
            "Estimate the rotation from the images (sparse features tracked on a downscaled panorama, a robust rotation "
            "fit; unreliable frames count as no rotation)."
        ),
    )
    external_max_age_s: float = Field(
        0.5,
        gt=0.0,
        le=60.0,
        description=(
            "A heading pushed to POST /ego (yaw/pitch/roll) replaces the image estimate while it is at most this many seconds old."
        ),
    )
    max_rate_deg_s: float = Field(
        720.0,
        ge=0.0,
        le=100000.0,
        description=(
            "A pushed heading (POST /ego, ros2.heading_topic) that turns faster than this from the latest accepted one, "
            "degrees a second (the whole 3D rotation over the two timestamps' difference, at least 10 ms), is refused "
            "and counted (/stats external_heading_jumps_refused): a wheeled robot turns at most a few hundred degrees a "
            "second and a camera drone less, so 720 leaves room for a fast turn while a flipped sign or a wrapped angle "
            "(180 degrees within a few samples) is refused. Once the latest accepted is more than external_max_age_s "
            "older, the next is taken whatever its turn (a new start). 0: no limit."
        ),
    )
    work_width: int = Field(
        320, ge=64, le=2048, description="The width of the estimator's grey work image, pixels (cost against accuracy)."
    )
    max_features: int = Field(120, ge=20, le=2000, description="The estimator's corner count (cost against accuracy).")
    pole_limit_deg: float = Field(
        65.0, ge=20.0, le=85.0, description="Points beyond this pitch (degrees) are not used: the panorama stretches them."
    )
