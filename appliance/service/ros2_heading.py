"""The robot's heading over ROS 2 (``ros2.heading_topic``): each Odometry's or Imu's orientation pushed as POST /ego's is.

Each message's orientation (and Odometry's position) goes to ``ExternalHeading``,
stamped with its header's time, so each frame gets the one slerped at its capture
time. The latest accepted Odometry's pose is kept besides: with ``ros2.odom_frame``
it places the camera on /tf.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from ..rotation import matrix_to_ypr, ros_to_camera
from .heading import ExternalHeading
from .ros2_dds import from_stamp

#: a heading stamped further ahead than this is a wrong clock, not a fresh heading (as POST /ego)
MAX_FUTURE_S = 5.0

#: a pose in odom_frame: position (x, y) metres, orientation (x, y, z, w) normalised
Pose = tuple[tuple[float, float], tuple[float, float, float, float]]


class HeadingSubscriber:
    """Takes the messages of heading_topic (Cyclone's listener thread); ``on_refused`` hears why one was not taken.

    ``odometry``: heading_topic carries nav_msgs/msg/Odometry (else sensor_msgs/msg/Imu)."""

    def __init__(self, heading: ExternalHeading | None, odometry: bool, on_refused: Callable[[BaseException], None]):
        self.heading = heading
        self.odometry = odometry
        self.on_refused = on_refused
        self.received = 0
        self.refused = 0  # a zero or non-finite orientation, a stamp too far ahead, a turn beyond ego.max_rate_deg_s
        self._odom: tuple[float, Pose] | None = None  # the latest accepted Odometry's stamp and pose

    def take_all(self, msgs: list[Any]) -> None:
        for msg in msgs:
            try:
                self.take(msg, time.time())
            except Exception as exc:  # a malformed message must not end Cyclone's thread
                self.refused += 1
                self.on_refused(exc)

    def take(self, msg: Any, now: float) -> None:
        """One message at wall-clock ``now``; a ValueError (or another) when it is refused."""
        assert self.heading is not None
        q = msg.pose.pose.orientation if self.odometry else msg.orientation
        stamp = from_stamp(msg.header.stamp.sec, msg.header.stamp.nanosec) or now  # a zero stamp: now
        if stamp > now + MAX_FUTURE_S:
            raise ValueError(f"stamp {stamp:.3f} is {stamp - now:.1f} s in the future (the clocks disagree)")
        yaw, pitch, roll = matrix_to_ypr(ros_to_camera((q.x, q.y, q.z, q.w)))
        position = None
        if self.odometry:
            p = msg.pose.pose.position
            if math.isfinite(p.x) and math.isfinite(p.y):
                position = (float(p.x), float(p.y))  # REP-103's x forward, y left: the appliance's world position
        self.heading.push(yaw, pitch, roll, stamp, now, position)
        self.received += 1
        if self.odometry and position is not None:  # only an accepted pose places the camera in odom_frame
            n = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
            self._odom = (stamp, (position, (q.x / n, q.y / n, q.z / n, q.w / n)))

    def odom_pose(self, t: float) -> Pose | None:
        """The latest accepted Odometry's pose for a frame captured at ``t`` (wall clock); None without one, or with
        one further than ego.external_max_age_s from ``t``."""
        odom = self._odom
        max_age = self.heading.max_age_s if self.heading is not None else math.inf
        if odom is None or abs(t - odom[0]) > max_age:
            return None
        return odom[1]
