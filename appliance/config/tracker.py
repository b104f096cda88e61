"""``[tracker]``: DeepSORT's association, gates and track lifetimes."""

from __future__ import annotations

import logging
from typing import Literal

from pydantic import Field, model_validator

from .base import Table

log = logging.getLogger(__name__)


class TrackerConfig(Table):
    """DeepSORT's parameters (Wojke et al. 2017; the values of its reference application)."""

    @model_validator(mode="before")
    @classmethod
    def _renamed_keys(cls, data):
        """gate_position_only is now gate: the old key still loads (true: "position", false: "box"), with a warning."""
        if isinstance(data, dict) and "gate_position_only" in data:
            if "gate" in data:
                raise ValueError("gate_position_only is the old form of gate: give only gate")
            old = data["gate_position_only"]
            if not isinstance(old, bool):
                raise ValueError(f"gate_position_only must be true or false, got {old!r} (it is now gate)")
            data = {k: v for k, v in data.items() if k != "gate_position_only"}
            data["gate"] = "position" if old else "box"
            log.warning('config: tracker.gate_position_only is deprecated, it is now tracker.gate = "%s"', data["gate"])
        return data

    cylinder: bool = Field(
        True,
        description=(
            "Track on the cylinder: Kalman innovation, gate and IoU take the short way across the seam; false is plain "
            "DeepSORT on the image (the paper's baseline)."
        ),
    )
    max_age: int = Field(30, ge=1, le=10000, description="Frames a confirmed track survives without a detection.")
    n_init: int = Field(3, ge=1, le=100, description="Hits before a track is confirmed.")
    n_init_views: int = Field(
        5,
        ge=0,
        le=100,
        description=(
            "Hits before a track that a perspective view started (beyond the band: detection.coverage below or sphere) is "
            "confirmed, where the model's false boxes are likelier (tools/beyond_band_check.py: on the meeting clip as "
            "filmed, 5 leaves no false track beyond the band, 3 leaves 11 track-frames per 1,000); 0 = n_init."
        ),
    )
    max_iou_distance: float = Field(0.7, gt=0.0, le=1.0, description="IoU stage: pairs with 1 - IoU above this are not matched.")
    max_cosine_distance: float = Field(
        0.2, gt=0.0, le=2.0, description="Appearance stage: pairs with cosine distance above this are not matched."
    )
    nn_budget: int = Field(100, ge=1, le=10000, description="Appearance stage: the gallery size per track (embeddings kept).")
    gate: Literal["either", "box", "position"] = Field(
        "either",
        description=(
            'Which detections may go to a track: "box" within the Kalman gate of its position, aspect and height (4 '
            'degrees of freedom, DeepSORT\'s), "position" within that of its position alone (2), "either" within one of '
            "the two. A detector's box height jitters by more than a steady track's 4-degree gate allows: there a person's "
            "own track, seen the frame before, was gated out and the track of someone else lost for a while, whose gate "
            'had grown, took them over (tests/test_footage.py); "position" alone breaks more tracks where a camera turns '
            "without compensation (docs/benchmarks.md). Formerly gate_position_only (true: position, false: box), which "
            "still loads, with a warning."
        ),
    )
    std_weight_position: float = Field(
        1.0 / 20, gt=0.0, le=10.0, description="Kalman position noise, relative to the box height (DeepSORT's 1/20)."
    )
    std_weight_velocity: float = Field(
        1.0 / 160, gt=0.0, le=10.0, description="Kalman velocity noise, relative to the box height (DeepSORT's 1/160)."
    )
    reid_skip_unambiguous: bool = Field(
        True, description="Skip the re-id embedding of a detection whose match is certain anyway (see reid_refresh_frames)."
    )
    reid_refresh_frames: int = Field(
        10,
        ge=1,
        le=10000,
        description="With reid_skip_unambiguous: each track's gallery is still refreshed at least every this many frames.",
    )
    chart_beyond_deg: float = Field(
        50.0,
        ge=10.0,
        le=90.0,
        description=(
            "Beyond this pitch (degrees, up or down) a track keeps its state in a chart of its own: the sphere turned to put "
            "the track at its centre, where a person walking under the camera moves smoothly instead of crossing every yaw "
            "of the panorama, whose pixels stretch without bound toward a pole (90: never). Back in the panorama 5 degrees "
            "inside."
        ),
    )
    # The reach's defaults, by reach_deg: a person 60 degrees wide (0.43 m away) unseen for 0.5 s reaches 109 degrees, so
    # a near person who swung round is taken up again; one 11 degrees wide (2.6 m away, seated across a table) unseen for
    # 4 s reaches 142, not the far side. At 2.0 m/s the second would reach 186, capped at 180: anywhere, no gate at all;
    # both hold from 1.21 to 1.81 m/s, and 1.5 (a walk) is between. The margin is the reach of a track seen last frame.
    max_speed_mps: float = Field(
        1.5,
        gt=0.0,
        le=20.0,
        description=(
            "The fastest a person is taken to move (metres per second): a track unseen for a while is matched only within "
            "the angle its person could have walked since its last hit, all of it along the circle around the camera, so "
            "however alike the appearance, a lost track is not taken up by someone on the far side. The reach in degrees: "
            "reach_margin_deg + degrees(max_speed_mps * seconds unseen / distance), at most 180, the distance estimated "
            "from the track's angular width (person_width_m). 1.5, a walk, lets a person 60 degrees wide (about 0.45 m "
            "away) be taken up again within 109 degrees after half a second, and keeps one 11 degrees wide (about 2.6 m "
            "away) unseen for 4 s within 142 degrees of where they were; a brisk 2.0 would let that one be taken up "
            "anywhere. On the cylinder only (the plain baseline has no directions)."
        ),
    )
    person_width_m: float = Field(
        0.5,
        gt=0.05,
        le=3.0,
        description=(
            "How wide a person's box is in metres (about the shoulders), to estimate their distance from its angular "
            "width for the reach (max_speed_mps): person_width_m / (2 tan(width / 2)). Smaller makes everyone nearer, "
            "so their reach wider."
        ),
    )
    reach_margin_deg: float = Field(
        10.0,
        ge=0.0,
        le=180.0,
        description=(
            "Degrees added to every track's reach (max_speed_mps) for the jitter of the boxes themselves: the reach of a "
            "track seen in the last frame; 180 turns the reach off."
        ),
    )
