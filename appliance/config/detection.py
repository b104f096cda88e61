"""``[detection]``: where people are looked for. The coverage picks the pictures (the band's sections, and the views
that "below" and "sphere" add); five tables say how each idea is set: ``band``, ``views``, ``schedule``, ``rules``
and ``zoom``."""

from __future__ import annotations

import logging
from typing import Literal, NamedTuple

from pydantic import Field, field_validator, model_validator

from .base import Table

log = logging.getLogger(__name__)


#: the floor share per coverage where ``schedule.tiles_per_call`` is 0 (0: all): a call takes as many tiles as fit into
#: a frame's time (pipeline.core.TILE_BUDGET_SHARE of it), never fewer than this (tools/sphere_cost_check.py: what a
#: share costs)
DEFAULT_TILES_PER_CALL = {"band": 0, "below": 8, "sphere": 8}

#: detection keys moved into the tables, old flat name -> (table, key): a file with the old one still loads, with a
#: warning that names the new one (sections_per_call is tiles_per_call's older name)
RENAMED_DETECTION_KEYS: dict[str, tuple[str, str]] = {
    "band_pitch_top": ("band", "pitch_top"),
    "band_pitch_bottom": ("band", "pitch_bottom"),
    "resize_width": ("band", "resize_width"),
    "resize_height": ("band", "resize_height"),
    "sections": ("band", "sections"),
    "section_width": ("band", "section_width"),
    "section_stride": ("band", "section_stride"),
    "keep_fraction": ("band", "keep_fraction"),
    "merge_iou": ("band", "merge_iou"),
    "views": ("views", "count"),
    "view_pitch_deg": ("views", "pitch_deg"),
    "view_fov_deg": ("views", "fov_deg"),
    "pole_fov_deg": ("views", "pole_fov_deg"),
    "pole_rotations": ("views", "pole_rotations"),
    "view_size": ("views", "size"),
    "pole_view_size": ("views", "pole_size"),
    "parallel": ("schedule", "parallel"),
    "tiles_per_call": ("schedule", "tiles_per_call"),
    "sections_per_call": ("schedule", "tiles_per_call"),
    "scan_period_s": ("schedule", "scan_period_s"),
    "track_period_s": ("schedule", "track_period_s"),
    "person_rules": ("rules", "enabled"),
    "view_min_score": ("rules", "min_score"),
    "zoom_below_deg": ("zoom", "below_deg"),
    "zoom_fill": ("zoom", "fill"),
    "zoom_size": ("zoom", "size"),
    "zoom_min_score": ("zoom", "min_score"),
}


class ViewAim(NamedTuple):
    """Where one perspective view looks, degrees: its axis (yaw, pitch), its roll about it and its field of view."""

    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    fov_deg: float


class BandConfig(Table):
    """The paper's crop, resize and sections (Section III-A): the band of the panorama kept for
    detection, resized and cut into overlapping sections, the last wrapping around the seam."""

    pitch_top: float = Field(
        40.0,
        gt=-90.0,
        le=90.0,
        description="The top of the band kept for detection, in degrees of pitch (40 to -40: rows 200-520 of a 1280x720 frame).",
    )
    pitch_bottom: float = Field(-40.0, ge=-90.0, lt=90.0, description="The bottom of the band kept for detection, in degrees of pitch.")
    resize_width: int = Field(
        2880, ge=32, le=16384, description="The band is resized to this width before it is cut into sections (the paper: 2880x720)."
    )
    resize_height: int = Field(720, ge=32, le=8192, description="The height the band is resized to before it is cut into sections.")
    sections: int = Field(6, ge=1, le=64, description="Number of overlapping sections; the last wraps around the seam.")
    section_width: int = Field(960, ge=32, le=16384, description="A section's width, in resized pixels.")
    section_stride: int = Field(480, ge=1, le=16384, description="The step from one section to the next, in resized pixels.")
    keep_fraction: float = Field(
        0.5, gt=0.0, le=1.0, description="A box is kept only if its center lies in this middle fraction of its section."
    )
    merge_iou: float = Field(
        0.5, gt=0.0, le=1.0, description="IoU above which boxes from different sections are one person (NMS on the cylinder)."
    )

    @model_validator(mode="after")
    def _check_layout(self):
        if self.pitch_top <= self.pitch_bottom:
            raise ValueError("pitch_top must be greater than pitch_bottom")
        if self.section_width > self.resize_width:
            raise ValueError("section_width must not exceed resize_width")
        if self.sections * self.section_stride < self.resize_width:
            raise ValueError(
                f"sections * section_stride ({self.sections * self.section_stride}) must cover resize_width "
                f"({self.resize_width}), or part of the panorama is never detected"
            )
        if self.keep_fraction * self.section_width < self.section_stride:
            raise ValueError(
                f"the middle parts (keep_fraction * section_width = {self.keep_fraction * self.section_width:g}) "
                f"must be at least section_stride ({self.section_stride}) wide, or gaps are never kept"
            )
        return self


class CoverageViewsConfig(Table):
    """The perspective views that coverage "below" and "sphere" add to the band: a ring looking
    down (and, for "sphere", its mirror looking up) and the poles (the nadir, the zenith)."""

    count: int = Field(8, ge=3, le=32, description="The number of views in each ring.")
    pitch_deg: float = Field(
        -40.0, ge=-80.0, le=-10.0, description="The pitch of the ring looking down, degrees; the ring looking up is at its negative."
    )
    fov_deg: float = Field(70.0, ge=20.0, le=120.0, description="How wide the rings' views are, degrees (horizontal and vertical).")
    pole_fov_deg: float = Field(90.0, ge=20.0, le=150.0, description="How wide the poles' views are (the nadir's, the zenith's), degrees.")
    pole_rotations: int = Field(
        6,
        ge=1,
        le=12,
        description=(
            "Seen from above people lie radially around the nadir (head outward), and the model finds them only near "
            "upright (tools/pole_rotation_check.py): each pole is looked at in this many views turned in equal steps, each "
            "keeping the people upright in it (1: a single view, for cameras nobody passes under)."
        ),
    )
    size: int = Field(416, ge=64, le=1280, multiple_of=32, description="The side of every ring's view, pixels (square; a multiple of 32).")
    pole_size: int = Field(
        320,
        ge=0,
        le=1280,
        multiple_of=32,
        description=(
            "The side of the poles' views, pixels (square; a multiple of 32, at least 64; 0: size). People there are near "
            "the camera, large in angle, so a smaller view finds them as well for less (docs/benchmarks.md)."
        ),
    )

    @field_validator("pole_size")
    @classmethod
    def _pole_size(cls, v: int) -> int:
        if 0 < v < 64:
            raise ValueError(f"pole_size {v}: 0 (size) or at least 64 pixels")
        return v


class ScheduleConfig(Table):
    """How the tiles (the band's sections and the views) are shared out among detector calls."""

    parallel: Literal["auto", "batch", "threads", "sequential"] = Field(
        "auto",
        description=(
            'How the tiles of a call run: "threads" (one single-threaded run per tile, on all cores), "batch" (one batched '
            'run), "sequential", or "auto" (the fastest measured: threads).'
        ),
    )
    tiles_per_call: int = Field(
        0,
        ge=0,
        le=64,
        description=(
            "Tiles one detector call takes. A tile is one picture the detector is given: a section of the band or one of "
            "coverage's views. Fewer: each call is cheaper, and the detector's time goes first to the tiles with tracks "
            "(vision.schedule); every tile is still detected at least every scan_period_s, those with tracks every "
            "track_period_s where the calls fit. 0: as many as fit into 0.8 of a frame's time (1 / the source's frame "
            "rate, measured from the frames' timestamps) at the measured cost per tile (a call's wall-clock time, "
            "detection, re-id and update, over its tiles; the largest of the last few calls): every tile on a slow source, "
            'never fewer than the coverage\'s share (all sections with "band", 8 with "below" and "sphere"), every tile on '
            "the first call and for a source that does not say its rate. The count then depends on the machine, in "
            "`appliance track` too: a faster one takes more tiles of the same file. /stats shows the count "
            "(tiles_per_call), the time and cost it follows (tile_budget_ms, tile_cost_ms) and each tile's detection age "
            "(tile_age_s)."
        ),
    )
    scan_period_s: float = Field(
        0.5,
        gt=0.0,
        le=60.0,
        description=(
            "With tiles_per_call: every tile is detected at least every this many seconds (sooner when the calls are fast "
            "enough), so a newcomer anywhere is found within that plus one call."
        ),
    )
    track_period_s: float = Field(
        0.2,
        gt=0.0,
        le=60.0,
        description="With tiles_per_call: the tiles with tracks are detected every this many seconds, where the calls fit.",
    )


class RulesConfig(Table):
    """Which of the views' boxes can be a person (vision/plausibility.py). The band's boxes, the
    paper's detection, are not judged."""

    enabled: bool = Field(
        True,
        description=(
            "Drop the views' boxes that cannot be a person: larger than a person can look in their direction (with "
            "mount.height_m: at the distance their feet give), or scored below min_score."
        ),
    )
    min_score: float = Field(
        0.4,
        ge=0.0,
        le=1.0,
        description=(
            "The least score of a view's box (detector.score_threshold still applies to the band): what a view sees from "
            "above (chair backs, a floor, a ceiling) scores like a person more often than the band's people do."
        ),
    )


class ZoomConfig(Table):
    """The second look at a view's box that the rules cannot judge by its size (vision/verify.py):
    the view rendered anew centred on it, and the box kept only where the detector finds a person there again."""

    below_deg: float = Field(
        12.0,
        ge=0.0,
        le=90.0,
        description=(
            "With the rules, a view's box less than this many degrees high is looked at again, zoomed in until it fills "
            "zoom.fill of the side (backs of chairs seen from above are the size of distant seated people; zoomed in, they "
            "are not found again). So is, in a view that holds it whole, a box beyond the size caps that only a person "
            "within reach, or a ghost filling a view, fills (vision/plausibility.py near_look). 0: no second look at "
            "either, and such a box is refused."
        ),
    )
    fill: float = Field(0.4, ge=0.05, le=0.9, description="The share of the zoomed view's side that the box's larger side fills.")
    size: int = Field(256, ge=64, le=1280, multiple_of=32, description="The side of a zoomed view, pixels (square; a multiple of 32).")
    min_score: float = Field(0.4, ge=0.0, le=1.0, description="The least score of the person a zoomed view must find where the box is.")


class DetectionConfig(Table):
    """Where people are looked for: the paper's band and sections, the views that coverage adds, how the detector's
    calls share them out, which views' boxes can be a person, and the second look at those that cannot be told."""

    mode: Literal["proposed", "baseline"] = Field(
        "proposed", description='"proposed": the paper\'s sections; "baseline": one detection on the whole band.'
    )
    coverage: Literal["band", "below", "sphere"] = Field(
        "band",
        description=(
            'Where people are looked for: "band" (the band\'s sections: a camera at chest height), "below" (also a ring of '
            'perspective views looking down and one of the nadir: a drone, a mast, a ceiling), "sphere" (also the mirror ring '
            "looking up and the zenith)."
        ),
    )
    max_pitch_deg: float = Field(
        90.0,
        ge=-90.0,
        le=90.0,
        description=(
            "Nobody is centred above this pitch in the world frame, degrees (every box, band or view, judged with the camera's "
            "orientation): 90 = anywhere; e.g. 30 for a drone that flies above people, not for a camera below a balcony."
        ),
    )
    band: BandConfig = BandConfig()
    views: CoverageViewsConfig = CoverageViewsConfig()
    schedule: ScheduleConfig = ScheduleConfig()
    rules: RulesConfig = RulesConfig()
    zoom: ZoomConfig = ZoomConfig()

    @model_validator(mode="before")
    @classmethod
    def _renamed_keys(cls, data):
        """The flat keys of earlier versions: each still works, moved into its table, with a warning that names the new key."""
        if not isinstance(data, dict):
            return data
        data = dict(data)
        for old, (table, key) in RENAMED_DETECTION_KEYS.items():
            # "views" is both the old count and the new table: only a number is the old key
            if old not in data or (old == "views" and not isinstance(data[old], (int, float))):
                continue
            value = data.pop(old)
            nested = data.get(table, {})
            if isinstance(nested, Table):
                nested = nested.model_dump()
            if not isinstance(nested, dict):
                raise ValueError(f"{table} must be a table")
            if key in nested:
                raise ValueError(f"{old} is the old name of {table}.{key}: give only {table}.{key}")
            log.warning("config: detection.%s is deprecated, it is now detection.%s.%s", old, table, key)
            data[table] = {**nested, key: value}
        return data

    @property
    def tiles(self) -> int:
        """The pictures the detector is given each scan: the band's sections and the coverage's views."""
        return self.band.sections + len(self.view_aims())

    def tiles_per_call_for(self, tiles: int) -> int:
        """How many of a frame's ``tiles`` one detector call takes: ``schedule.tiles_per_call``; where it is 0, the
        fewest (the coverage's floor share: the pipeline's scheduler takes as many more as fit into a frame's time)."""
        per_call = self.schedule.tiles_per_call or DEFAULT_TILES_PER_CALL[self.coverage] or tiles
        return max(1, min(per_call, tiles))

    def view_aims(self) -> list[ViewAim]:
        """Where the perspective views that the coverage adds to the band look (none for "band"), lowest first:
        the nadir's turned views, the ring(s), the zenith's (sphere)."""
        if self.coverage == "band":
            return []
        v = self.views
        pitches = [v.pitch_deg] if self.coverage == "below" else [v.pitch_deg, -v.pitch_deg]
        rolls = [360.0 * r / v.pole_rotations for r in range(v.pole_rotations)]
        aims = [ViewAim(0.0, -90.0, roll, v.pole_fov_deg) for roll in rolls]
        for pitch in pitches:
            # yaw wrapped into [-180, 180), as geometry.wrap_yaw does
            aims.extend(ViewAim((360.0 * k / v.count + 180.0) % 360.0 - 180.0, pitch, 0.0, v.fov_deg) for k in range(v.count))
        if self.coverage == "sphere":
            aims.extend(ViewAim(0.0, 90.0, roll, v.pole_fov_deg) for roll in rolls)
        return aims

    @model_validator(mode="after")
    def _check_tiles(self):
        per_call, tiles = self.schedule.tiles_per_call, self.tiles
        if per_call > tiles:
            raise ValueError(
                f"schedule.tiles_per_call ({per_call}) must not exceed the tiles: the sections ({self.band.sections}) "
                f"and the views ({tiles - self.band.sections}) that coverage {self.coverage!r} has"
            )
        return self
