"""Response schemas of the API (what /docs shows; handlers that serve pre-serialised JSON declare them too).

A track, its floor position and the camera's motion are defined once, where they are made
(``pipeline.TrackReport``, ``places.ground.Ground``, ``pipeline.ego.CameraReport``); the frame
around them is defined here.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ...pipeline import TrackReport
from ...pipeline.ego import CameraReport


class TracksOut(BaseModel):
    frame: int = Field(description="source frame index, -1 before the first frame")
    seq: int | None = Field(None, description="update sequence number, from 1")
    run: int | None = Field(
        None,
        description="the continuous stretch of input, from 1: a loop, a camera back after a long gap or a new frame size begins the next, and every track ends",
    )
    timestamp: float | None = Field(description="capture wall-clock time, seconds since the epoch")
    size: list[int] | None = Field(description="panorama width, height")
    detected: bool = Field(description="whether the detector ran on this frame (else the tracks coast on their prediction)")
    camera: CameraReport | None = None
    tracks: list[TrackReport]
    zones: dict[str, int] = Field(default_factory=dict, description="each zone's head count")
    privacy: list[dict] | None = Field(
        None,
        description="the privacy sectors masked in this frame's pictures, in its camera frame: yaw_deg [from, to] clockwise,"
        " pitch_deg [low, high], frame, margin_deg, ignore, whole (true: the whole picture, the heading being unsure); null without [privacy]",
    )
    age_s: float | None = Field(None, description="seconds since this frame was captured: a camera gone makes it grow")


class HealthOut(BaseModel):
    status: str = Field(description="ok or degraded")
    serving: bool
    processing: bool
    ready: bool
    camera_connected: bool
    source: str
    embedded_default_source: bool
    last_frame_age_s: float | None
    source_error: str | None
    detector: str
    detector_loaded: bool
    reid_loaded: bool
    reid_provider: str | None = Field(None, description="where the re-id embedder runs (cpu, openvino, ...); null without one")
    seams: str | None = Field(
        None,
        description="a dual-fisheye camera's seam agreement: ok, misaligned (recalibrate / recalibrating / why a fit was refused), or not measured yet",
    )
    attitude: str = Field(
        "off",
        description="the flight controller's attitude ([mavlink]): ok (fresh: the camera's orientation), stale (the image estimate serves), off",
    )


class ZonePersonOut(BaseModel):
    id: int
    dwell_s: float = Field(description="seconds since they entered")


class ZoneOut(BaseModel):
    name: str
    kind: str = Field(description="sector (of the sphere) or floor (a polygon)")
    frame: str = Field(description="world or camera")
    yaw_deg: list[float] | None = Field(description="a sector: [from, to] clockwise, degrees")
    pitch_deg: list[float] | None = Field(description="a sector: [low, high]; null: every pitch")
    polygon_m: list[list[float]] | None = Field(description="a floor zone: corners [x forward, y left] in metres")
    count: int = Field(description="people inside now")
    people: list[ZonePersonOut]


class TripwireOut(BaseModel):
    name: str
    frame: str
    from_m: list[float] | None = Field(description="a floor segment's start [x, y], metres")
    to_m: list[float] | None
    yaw_deg: float | None = Field(description="a bearing: the ray from the camera at this yaw")
    direction: str = Field(description="which crossings count: both, left_to_right, right_to_left")
    crossings: dict[str, int] = Field(description="crossings counted each way since the start")


class ZonesOut(BaseModel):
    frame: int = Field(description="the frame the occupancy was last judged on; -1 before the first")
    zones: list[ZoneOut]
    tripwires: list[TripwireOut]


class EgoIn(BaseModel):
    """The camera's heading in the world (the robot's, with the mount applied): degrees, as ypr_to_matrix composes them."""

    model_config = ConfigDict(extra="forbid")

    yaw: float = Field(ge=-360.0, le=360.0, allow_inf_nan=False, description="degrees, positive turns right")
    pitch: float = Field(0.0, ge=-90.0, le=90.0, allow_inf_nan=False, description="degrees, positive tilts up")
    roll: float = Field(0.0, ge=-180.0, le=180.0, allow_inf_nan=False, description="degrees")
    timestamp: float | None = Field(
        None, gt=0.0, allow_inf_nan=False, description="seconds since the epoch when it was measured; default: now"
    )
    x_m: float | None = Field(
        None, ge=-1e6, le=1e6, allow_inf_nan=False, description="the robot's position in the world, metres forward (with y_m)"
    )
    y_m: float | None = Field(None, ge=-1e6, le=1e6, allow_inf_nan=False, description="metres to the left (with x_m)")

    @model_validator(mode="after")
    def _both_or_neither(self):
        if (self.x_m is None) != (self.y_m is None):
            raise ValueError("x_m and y_m go together")
        return self


class EgoOut(BaseModel):
    accepted: bool
    fresh: bool = Field(description="whether it is recent enough to be used (ego.external_max_age_s)")
    age_s: float
    max_age_s: float


class EventOut(BaseModel):
    seq: int = Field(description="the row's number in the history, increasing")
    invocation: int = Field(
        description="the start of the daemon that wrote it (numbered from 1): track ids start again at 1 in each invocation"
        " and go on across the runs within one"
    )
    time: float = Field(description="wall-clock time, seconds since the epoch")
    type: str = Field(description="new, lost, crossed_seam, zone_enter, zone_leave, loiter or tripwire")
    id: int = Field(description="the track id (within its invocation)")
    yaw: float | None = Field(description="degrees, for crossed_seam")
    place: str | None = Field(None, description="the zone (zone_enter, zone_leave, loiter) or the tripwire")
    direction: str | None = Field(None, description="tripwire: left_to_right or right_to_left, looking along it")
    dwell_s: float | None = Field(None, description="zone_leave, loiter: seconds in the zone")


class EventsPage(BaseModel):
    events: list[EventOut]
    next: int | None = Field(description="pass as `after` for the next page; null on the last page")


class TrackHistoryOut(BaseModel):
    seq: int
    invocation: int = Field(description="the start of the daemon that wrote it, as in /events")
    id: int = Field(description="the track id (within its invocation)")
    first_seen: float
    last_seen: float
    duration_s: float
    seam_crossings: int
    bearings: list[int] = Field(description="10-degree bins of world yaw the track covered (their lower edges, degrees)")


class TracksHistoryPage(BaseModel):
    tracks: list[TrackHistoryOut]
    next: int | None
