"""``[ros2]``: publishing over DDS with ROS 2's messages, and the heading read from a topic."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from .base import Table


class Ros2Config(Table):
    """ROS 2 over DDS (off by default): Eclipse Cyclone DDS, ROS 2's own middleware, publishes the tracks
    (``appliance_msgs/msg/PersonTrackArray``), the masked panorama (``sensor_msgs/msg/CompressedImage``) and the camera's
    orientation (``geometry_msgs/msg/QuaternionStamped``) under ROS 2's topic and type names, with mount.height_m the
    people on the floor (``people_msgs/msg/People``, as a social costmap layer reads them), the camera's pose on /tf and
    optionally ``vision_msgs/msg/Detection3DArray``, and takes the robot's orientation from ``nav_msgs/msg/Odometry`` or
    ``sensor_msgs/msg/Imu`` as the pushed heading. No ROS installation is needed. DDS has no authentication of its own,
    so by default it runs on the loopback interface only (network); /stats (ros2_*) counts what was sent."""

    enabled: bool = Field(False, description="Publish over DDS (and subscribe to heading_topic).")
    domain_id: int = Field(0, ge=0, le=232, description="The DDS domain: ROS 2's ROS_DOMAIN_ID.")
    namespace: str = Field(
        "/appliance",
        description='The topics\' namespace: "/appliance" gives /appliance/tracks, /appliance/image/compressed, /appliance/camera_orientation.',
    )
    frame_id: str = Field("appliance_camera", description="The header.frame_id of what is published: the camera's frame (REP-103 axes).")
    world_frame_id: str = Field(
        "appliance_world", description="The frame_id of the world the camera's orientation is given in; /tf's parent of frame_id."
    )
    odom_frame: str = Field(
        "",
        description=(
            'The robot\'s odometry frame, e.g. "odom": /tf then places frame_id in it from the latest Odometry on heading_topic '
            "(which must carry nav_msgs/msg/Odometry) instead of in world_frame_id; empty: world_frame_id."
        ),
    )
    people_frame: str = Field(
        "",
        description="The header.frame_id of people_topic and detections_topic (their positions); empty: odom_frame, else world_frame_id.",
    )
    image_hz: float = Field(
        1.0, ge=0.0, le=30.0, description="Panoramas published per second at most (JPEG of the privacy-masked picture); 0: none."
    )
    image_quality: int = Field(80, ge=1, le=100, description="The published panorama's JPEG quality.")
    people_topic: str = Field(
        "/people",
        description=(
            "people_msgs/msg/People of the people on the floor (needs mount.height_m), best effort, as "
            "nav2_social_costmap_plugin subscribes; a name without a leading / is taken from the root; empty: none."
        ),
    )
    tf_topic: str = Field(
        "/tf", description="tf2_msgs/msg/TFMessage of the camera's pose (frame_id in world_frame_id or odom_frame); empty: none."
    )
    detections_topic: str = Field(
        "", description="vision_msgs/msg/Detection3DArray of the people on the floor (needs mount.height_m); empty: none."
    )
    queue: int = Field(
        32, ge=1, le=1024, description="Updates waiting for the publisher thread; beyond it the oldest is dropped and counted."
    )
    heading_topic: str = Field(
        "", description='The robot\'s orientation to follow, e.g. "/odom" (a name without a leading / is taken from the root); empty: none.'
    )
    heading_type: Literal["odometry", "imu"] = Field(
        "odometry",
        description="What heading_topic carries: nav_msgs/msg/Odometry (orientation and position) or sensor_msgs/msg/Imu (orientation).",
    )
    network: Literal["loopback", "lan"] = Field(
        "loopback",
        description=(
            'Where DDS is reachable: "loopback" (this computer only: a ROS 2 node or bridge here, on loopback as well, '
            'relays to the robot) or "lan" (Cyclone DDS\'s own choice of interface: any participant on the network '
            "reads the tracks and pictures and can push a heading, with no authentication). Not used when dds_config or "
            "the CYCLONEDDS_URI environment variable gives a Cyclone DDS configuration."
        ),
    )
    dds_config: str = Field(
        "",
        description=(
            "A Cyclone DDS configuration file (XML) of your own, e.g. with interfaces, peers or DDS Security "
            '(SROS 2); it is used instead of network and of CYCLONEDDS_URI. "": none.'
        ),
    )

    @field_validator("namespace", "heading_topic", "people_topic", "tf_topic", "detections_topic")
    @classmethod
    def _check_topic(cls, name: str) -> str:
        return check_ros2_name(name)

    @field_validator("frame_id", "world_frame_id", "odom_frame", "people_frame")
    @classmethod
    def _check_frame(cls, name: str) -> str:
        name = name.strip()
        # tf2 refuses a frame id with a leading /
        if name.startswith("/") or any(c.isspace() for c in name):
            raise ValueError(f"{name!r}: a tf2 frame id has no leading / and no spaces, e.g. odom or appliance_camera")
        return name

    @model_validator(mode="after")
    def _check_frames(self) -> Ros2Config:
        if not self.frame_id or not self.world_frame_id:
            raise ValueError("frame_id and world_frame_id need a name (the camera's frame and the world's)")
        if self.odom_frame and (not self.heading_topic or self.heading_type != "odometry"):
            raise ValueError("odom_frame places the camera from the robot's Odometry: it needs heading_topic with heading_type odometry")
        if self.frame_id in (self.world_frame_id, self.odom_frame):
            raise ValueError(f"frame_id {self.frame_id!r} must differ from world_frame_id and odom_frame (/tf's parent)")
        return self


def check_ros2_name(name: str) -> str:
    """``name`` if it is a ROS 2 topic name or namespace (letters, digits, _ and /, no empty level); a ValueError else."""
    name = name.strip()
    if not name:
        return name
    body = name.strip("/")
    if not body or any(not part or not (part[0].isalpha() or part[0] == "_") for part in body.split("/")):
        raise ValueError(f"{name!r}: expected a ROS 2 name such as /appliance or /odom (levels start with a letter or _)")
    if any(not (c.isalnum() or c in "_/") for c in body) or not body.isascii():
        raise ValueError(f"{name!r}: a ROS 2 name holds letters, digits, _ and / only")
    return "/" + body
