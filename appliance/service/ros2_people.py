"""The people of one update as ROS 2 messages (``m``: the ``ros2_msgs`` module, imported once DDS is open).

Every shown track is an ``appliance_msgs/msg/PersonTrack``; those with a finite floor
position are besides a ``people_msgs/msg/Person`` (as a social costmap layer reads
them) and a ``vision_msgs/msg/Detection3D`` (a box standing on the floor).
"""

from __future__ import annotations

import math
from typing import Any

from ..pipeline import TrackReport

#: each Person's tags on /people (tagnames), in this order: the REP-103 bearing from the camera (degrees, counter-
#: clockwise in people_frame), the distance on the floor, the zones the person is in (comma-separated), one standard
#: deviation of the position (metres)
PEOPLE_TAGS = ("bearing_deg", "distance_m", "zones", "position_std_m")


def person_track(m: Any, t: TrackReport) -> Any:
    """``appliance_msgs/msg/PersonTrack`` of one track (``m``: the ``ros2_msgs`` module)."""
    g = t.ground
    return m.PersonTrack(
        id=int(t.id),
        yaw_deg=float(t.yaw),
        pitch_deg=float(t.pitch),
        world_yaw_deg=float(t.world_yaw),
        world_pitch_deg=float(t.world_pitch),
        width_deg=float(t.width_deg),
        height_deg=float(t.height_deg),
        box=[float(v) for v in t.box],
        confidence=float(t.confidence),
        age=int(t.age),
        has_ground=g is not None,
        x_m=0.0 if g is None else float(g.x_m),
        y_m=0.0 if g is None else float(g.y_m),
        world_x_m=0.0 if g is None else float(g.world_x_m),
        world_y_m=0.0 if g is None else float(g.world_y_m),
        ground_uncertainty_m=0.0 if g is None else float(g.uncertainty_m),
    )


def _bearing_deg(world_yaw_deg: float) -> float:
    """REP-103's bearing (counter-clockwise, degrees in (-180, 180]) of a world yaw (the appliance's: clockwise)."""
    b = -float(world_yaw_deg) % 360.0
    return b - 360.0 if b > 180.0 else b


def person(m: Any, t: TrackReport) -> Any:
    """``people_msgs/msg/Person`` of one track with a floor position: ``name`` its id, ``position`` and ``velocity``
    (m, m/s) on the floor of the world (z 0), ``reliability`` its confidence, :data:`PEOPLE_TAGS` as strings."""
    g = t.ground
    assert g is not None
    h = math.radians(g.heading_deg)  # world yaw, clockwise: REP-103's y is to the left
    velocity = m.Point(g.speed_mps * math.cos(h), -g.speed_mps * math.sin(h), 0.0)
    tags = [f"{_bearing_deg(t.world_yaw):.1f}", f"{g.distance_m:.2f}", ",".join(sorted(t.zones)), f"{g.uncertainty_m:.2f}"]
    return m.Person(
        name=str(int(t.id)),
        position=m.Point(float(g.world_x_m), float(g.world_y_m), 0.0),
        velocity=velocity,
        reliability=min(max(float(t.confidence), 0.0), 1.0),
        tagnames=list(PEOPLE_TAGS),
        tags=tags,
    )


def placed(tracks: list[TrackReport]) -> list[TrackReport]:
    """The shown tracks with a finite floor position: the others have no place on a costmap."""
    return [t for t in tracks if t.ground is not None and math.isfinite(t.ground.world_x_m) and math.isfinite(t.ground.world_y_m)]


def people_message(m: Any, header: Any, tracks: list[TrackReport]) -> Any:
    """``people_msgs/msg/People`` of the shown tracks that have a floor position (:func:`placed`)."""
    return m.People(header, [person(m, t) for t in placed(tracks)])


def detection(m: Any, header: Any, t: TrackReport, person_height_m: float) -> Any:
    """``vision_msgs/msg/Detection3D`` of one track with a floor position: the box (metres) standing on the floor
    where the person does, as wide (and deep) as the box's angular width at their distance, ``person_height_m`` tall;
    one hypothesis ``person`` scored by the confidence, its pose the floor position with its variance."""
    g = t.ground
    assert g is not None
    x, y = float(g.world_x_m), float(g.world_y_m)
    width = 2.0 * g.distance_m * math.tan(math.radians(min(float(t.width_deg), 179.0)) / 2.0)
    var = float(g.uncertainty_m) ** 2
    covariance = [0.0] * 36
    covariance[0] = covariance[7] = var  # x, y of the row-major 6x6 (x, y, z, rotations): the rest unknown, 0
    floor = m.PoseWithCovariance(m.Pose(m.Point(x, y, 0.0), m.Quaternion()), covariance)
    hypothesis = m.ObjectHypothesisWithPose(m.ObjectHypothesis("person", min(max(float(t.confidence), 0.0), 1.0)), floor)
    box = m.BoundingBox3D(m.Pose(m.Point(x, y, person_height_m / 2.0), m.Quaternion()), m.Vector3(width, width, person_height_m))
    return m.Detection3D(header, [hypothesis], box, str(int(t.id)))


def detections_message(m: Any, header: Any, tracks: list[TrackReport], person_height_m: float) -> Any:
    """``vision_msgs/msg/Detection3DArray`` of the shown tracks that have a floor position (:func:`placed`)."""
    return m.Detection3DArray(header, [detection(m, header, t, person_height_m) for t in placed(tracks)])
