"""Response schemas of the API (what /docs shows; handlers that serve pre-serialised JSON declare them too)."""

from __future__ import annotations

from pydantic import BaseModel, Field


class TrackOut(BaseModel):
    id: int
    box: list[float] = Field(description="x, y, w, h in panorama pixels; x in [0, W), x + w > W across the seam")
    yaw: float = Field(description="degrees, -180..180, of the box center")
    pitch: float = Field(description="degrees, -90..90, of the box center")
    width_deg: float
    height_deg: float
    yaw_rate: float = Field(description="degrees per second")
    pitch_rate: float = Field(description="degrees per second")
    age: int = Field(description="frames since the track started")
    last_seen: int = Field(description="source frame index (from 0) of its last detection")
    confidence: float
    seam_crossings: int


class TracksOut(BaseModel):
    frame: int = Field(description="source frame index, -1 before the first frame")
    seq: int | None = Field(None, description="update sequence number, from 1")
    timestamp: float | None = Field(description="capture wall-clock time, seconds since the epoch")
    size: list[int] | None = Field(description="panorama width, height")
    detected: bool = Field(description="whether the detector ran on this frame (else the tracks coast on their prediction)")
    tracks: list[TrackOut]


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


class Endpoints(BaseModel):
    endpoints: list[str]
