"""What clients see of each track in one frame (``TrackReport``), made from the tracker's confirmed tracks."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

from pydantic import Field

from .. import geometry
from ..charts import chart_centres, chart_velocity_to_panorama, direction_angles
from ..places.ground import Ground
from ..rotation import matrix_to_ypr
from ..tracking import Tracker
from .ego import CameraMotion
from .floor_positions import FloorPositions


@dataclass
class TrackReport:
    """What clients see of one track in one frame, in input-frame pixels and degrees: the API's schema of a track
    (``/tracks``, the WebSocket, MQTT and ``track --jsonl`` all send ``as_dict``)."""

    id: int
    box: Annotated[list[float], Field(description="x, y, w, h in panorama pixels; x in [0, W), x + w > W across the seam")]
    yaw: Annotated[float, Field(description="degrees, -180..180, of the box center in the current frame: where to point a camera now")]
    pitch: Annotated[float, Field(description="degrees, -90..90, of the box center in the current frame")]
    world_yaw: Annotated[float, Field(description="degrees, relative to the heading at start (or to the pushed heading)")]
    world_pitch: float
    width_deg: float
    height_deg: float
    yaw_rate: Annotated[float, Field(description="the person's own motion, degrees per second (frame timestamps)")]
    pitch_rate: Annotated[float, Field(description="degrees per second")]
    age: Annotated[int, Field(description="frames since the track started")]
    last_seen: Annotated[int, Field(description="source frame index (from 0) of its last detection")]
    confidence: float
    seam_crossings: int
    ground: Annotated[Ground | None, Field(description="where the person stands; null without mount.height_m or a usable box")] = None
    zones: Annotated[dict[str, float], Field(description="the zones the person is in: seconds since they entered each")] = field(
        default_factory=dict
    )

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["ground"] = None if self.ground is None else self.ground.as_dict()
        d["zones"] = {k: round(v, 2) for k, v in self.zones.items()}
        return d


def track_reports(
    tracker: Tracker, w: int, h: int, motion: CameraMotion, floor: FloorPositions, frame_interval: float
) -> list[TrackReport]:
    """What clients see of ``tracker``'s confirmed tracks in a ``w`` x ``h`` panorama: directions in the camera's
    frame and (by ``motion``'s orientation) the world's, rates per second of ``frame_interval``, and where each
    person stands (with ``floor``'s filters, which forget the tracks the tracker no longer holds)."""
    out = []
    per_second = 1.0 / frame_interval  # Kalman velocities are per processed frame
    heading = matrix_to_ypr(motion.orientation)[0]
    if floor.tracks is not None:
        floor.tracks.forget({t.track_id for t in tracker.tracks})
    for t in tracker.output_tracks():
        box = geometry.clip_boxes(tracker.panorama_box(t)[None], w, h, cylinder=bool(tracker.width))[0]
        if t.chart is None:
            ((yaw, pitch),) = geometry.box_center_angles(box[None], w, h)
            ((wd, hd),) = geometry.box_angular_size(box[None], w, h)
            vx, vy = t.velocity()
        else:  # in a chart: its centre's direction, its size in arc, its motion as the panorama sees it
            yaw, pitch = direction_angles(chart_centres(t.mean[None, :2], t.chart[None], w, h)[0])
            wd, hd = float(t.mean[2] * t.mean[3]) * 360.0 / w, float(t.mean[3]) * 180.0 / h
            vx, vy = chart_velocity_to_panorama(t.mean, t.chart, w, h)
        world_yaw, world_pitch = motion.world_bearings(yaw, pitch)
        ground = None
        if floor.tracks is not None:
            ground = floor.ground(
                t.track_id,
                int(t.last_seen),
                box,
                t.chart is None,
                yaw,
                pitch,
                hd,
                float(world_yaw),
                w,
                h,
                heading,
                motion.orientation,
                frame_interval,
            )
        out.append(
            TrackReport(
                id=t.track_id,
                box=[float(v) for v in box],
                yaw=float(yaw),
                pitch=float(pitch),
                world_yaw=float(world_yaw),
                world_pitch=float(world_pitch),
                width_deg=float(wd),
                height_deg=float(hd),
                yaw_rate=float(vx * 360.0 / w * per_second),
                pitch_rate=float(-vy * 180.0 / h * per_second),
                age=int(t.age),
                last_seen=int(t.last_seen),
                confidence=float(t.score),
                seam_crossings=int(t.seam_crossings),
                ground=ground,
            )
        )
    return out
