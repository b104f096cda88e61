"""ROS 2 over DDS (``[ros2]``, off by default): Eclipse Cyclone DDS publishes and subscribes as a ROS 2 node would.

Topics, under ``ros2.namespace`` (``/appliance``), with ROS 2's DDS names (``rt/appliance/tracks``) and types
(``appliance_msgs::msg::dds_::PersonTrackArray_``, plain CDR: ``service.ros2_msgs``):

* ``tracks``: ``appliance_msgs/msg/PersonTrackArray``, every published update; reliable, keep last 10 (ROS 2's default).
* ``image/compressed``: ``sensor_msgs/msg/CompressedImage``, the privacy-masked panorama as JPEG, at most ``image_hz``
  a second; best effort, keep last 5 (ROS 2's sensor-data profile).
* ``camera_orientation``: ``geometry_msgs/msg/QuaternionStamped``, the camera's orientation in the world with each
  update; reliable, keep last 10.
* ``people_topic`` (``/people``, from the root as a social costmap layer subscribes; with ``mount.height_m`` only):
  ``people_msgs/msg/People``, one ``Person`` per shown track with a floor position, in ``people_frame``; best effort,
  keep last 5, volatile (ROS 2's sensor-data profile, which nav2_social_costmap_plugin subscribes with).
* ``tf_topic`` (``/tf``): ``tf2_msgs/msg/TFMessage``, ``frame_id`` (the camera) in ``world_frame_id`` at the camera's
  orientation, its pushed position and ``mount.height_m`` up; or, with ``odom_frame``, in ``odom_frame`` at the
  latest Odometry's pose. Reliable, keep last 100, volatile (tf2's broadcaster and listener).
* ``detections_topic`` (off by default; with ``mount.height_m`` only): ``vision_msgs/msg/Detection3DArray``, one
  ``Detection3D`` per person of ``people_topic``; reliable, keep last 10.
* ``heading_topic`` (subscribed, when set): ``nav_msgs/msg/Odometry`` or ``sensor_msgs/msg/Imu``; each message's
  orientation (and Odometry's position) goes to ``ExternalHeading`` as POST /ego's do, stamped with its header's time,
  so each frame gets the one slerped at its capture time. Best effort, keep last 10: it matches a reliable or a
  best-effort publisher.

Every header is stamped with the frame's capture time (wall clock); ``frame_id`` is ``ros2.frame_id`` (the camera)
and the orientation's is ``ros2.world_frame_id``. Frames follow REP-103: x forward, y left, z up, for the camera and
the world alike; ``rotation.FLU_TO_CAMERA`` turns them into ``appliance.rotation``'s axes (x right, y up, z forward), so a
robot turning left (ROS yaw +) is a camera turning left (the appliance's yaw -).

Where DDS is reachable (``ros2.dds_config``, ``CYCLONEDDS_URI``, ``ros2.network``) and the DDS entities are
``service.ros2_dds``'s; the heading subscriber is ``service.ros2_heading``'s, the people's messages
``service.ros2_people``'s. DDS authenticates no one: on the LAN any participant in the domain reads the tracks and
pictures and can push a heading; the appliance does not set up DDS Security.

``offer`` (the loop's thread) only appends to a bounded deque, the oldest dropped and counted; the publisher thread
masks and encodes the picture and writes. ``cyclonedds`` is imported in ``start``: a missing or broken DDS library
stops only this outlet (``/stats``: ``ros2_state`` failed, ``ros2_error``), never the daemon.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from ..config import PrivacyConfig, Ros2Config
from ..pipeline import TrackReport
from ..places.privacy import PrivacyMask
from ..rotation import camera_to_ros
from .heading import ExternalHeading
from .ros2_dds import LOOPBACK_CONFIG, DdsEndpoints, dds_network, dds_settings, dds_topic, from_stamp, to_stamp
from .ros2_heading import HeadingSubscriber
from .ros2_people import PEOPLE_TAGS, detections_message, people_message, person_track

#: the bridge, its figures, and the names of ROS 2 on DDS it publishes with (defined in ros2_dds and ros2_people)
__all__ = [
    "LOOPBACK_CONFIG",
    "PEOPLE_TAGS",
    "Ros2Bridge",
    "Ros2Stats",
    "Ros2Update",
    "dds_network",
    "dds_settings",
    "dds_topic",
    "from_stamp",
    "off_stats",
    "to_stamp",
]

log = logging.getLogger(__name__)


# -- the figures --------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Ros2Stats:
    """The bridge's figures; /stats shows each as ``ros2_<name>``."""

    state: str  # starting, running, failed (off: the section is disabled)
    network: str  # where DDS is reachable: loopback, lan, dds_config (ros2.dds_config), CYCLONEDDS_URI
    queue: int
    tracks_sent: int
    images_sent: int
    orientations_sent: int
    people_sent: int  # People messages (people_topic)
    transforms_sent: int  # TFMessages (tf_topic)
    detections_sent: int  # Detection3DArrays (detections_topic)
    dropped: int  # updates dropped from a full queue, oldest first
    headings_received: int
    headings_refused: int  # a zero or non-finite orientation, a stamp too far ahead, a turn beyond ego.max_rate_deg_s
    error: str | None

    def as_dict(self) -> dict:
        return {f"ros2_{k}": v for k, v in asdict(self).items()}


def off_stats() -> dict:
    """/stats with [ros2] off."""
    return {"ros2_state": "off"}


@dataclass(frozen=True)
class Ros2Update:
    """What the bridge publishes of one update (taken on the loop's thread; the arrays are not changed afterwards)."""

    seq: int
    captured_at: float  # wall clock
    size: tuple[int, int]  # panorama width, height
    tracks: list[TrackReport]
    orientation: np.ndarray  # (3, 3) camera-to-world
    uncertainty_deg: float
    image: np.ndarray | None  # the unmasked panorama, only when a picture is due
    position: tuple[float, float] = (0.0, 0.0)  # the camera's in the world, metres (x forward, y left): pushed, else 0, 0


# -- the bridge ---------------------------------------------------------------------------------------------------------
class Ros2Bridge:
    """The publisher thread on ``dds`` (one participant, a writer per topic), with ``headings`` taking heading_topic's
    messages; ``offer`` never blocks.

    ``mount_height_m``: the lens above the floor (``mount.height_m``; 0: unknown, then nothing on people_topic or
    detections_topic and the camera at z 0 on /tf); ``person_height_m``: a Detection3D's box height."""

    def __init__(
        self,
        cfg: Ros2Config,
        privacy: PrivacyConfig,
        heading: ExternalHeading | None = None,
        mount_height_m: float = 0.0,
        person_height_m: float = 1.7,
    ):
        self.cfg = cfg
        self.heading = heading
        self.mount_height_m = float(mount_height_m or 0.0)
        self.person_height_m = float(person_height_m)
        self.privacy = PrivacyMask(privacy)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._queue: collections.deque[Ros2Update] = collections.deque()
        self._next_image = -math.inf
        self.state = "starting"
        self.error: str | None = None
        self.tracks_sent = self.images_sent = self.orientations_sent = 0
        self.people_sent = self.transforms_sent = self.detections_sent = 0
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="ros2", daemon=True)
        self.dds = DdsEndpoints(cfg)
        self.headings = HeadingSubscriber(
            heading, cfg.heading_type == "odometry", lambda exc: self._fail_once(f"heading refused: {_describe(exc)}")
        )

    @property
    def topics(self) -> dict[str, str]:
        """The DDS topic of each thing published: ``tracks``, ``image/compressed``, ``camera_orientation`` in the
        namespace, and where configured ``people``, ``tf`` and ``detections`` (taken from the root)."""
        cfg = self.cfg
        ns = cfg.namespace or "/"
        out = {k: dds_topic(ns, k) for k in ("tracks", "image/compressed", "camera_orientation")}
        on_floor = self.mount_height_m > 0  # a position on the floor needs the camera's height
        for key, name, needs_floor in (
            ("people", cfg.people_topic, True),
            ("tf", cfg.tf_topic, False),
            ("detections", cfg.detections_topic, True),
        ):
            if name and (on_floor or not needs_floor):
                out[key] = dds_topic(name, "")
        return out

    @property
    def people_frame(self) -> str:
        """The frame_id of /people and the detections: ros2.people_frame, else odom_frame, else world_frame_id."""
        return self.cfg.people_frame or self.cfg.odom_frame or self.cfg.world_frame_id

    @property
    def tf_parent(self) -> str:
        """The frame /tf places the camera in: odom_frame, else world_frame_id."""
        return self.cfg.odom_frame or self.cfg.world_frame_id

    @property
    def network(self) -> str:
        """Where DDS is reachable (``ros2_dds.dds_network``): loopback, lan, dds_config, CYCLONEDDS_URI."""
        return self.dds.network

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        try:
            from . import ros2_msgs  # it imports cyclonedds: only here, with [ros2] on

            self.dds.open(ros2_msgs, self.topics, self.headings.take_all if self.heading is not None else None)
        except Exception as exc:  # a missing or broken DDS library, no usable interface: only [ros2] stops
            self.state = "failed"
            self.error = _describe(exc)
            log.error("ros2: cannot start DDS (domain %d): %s; nothing is published over ROS 2", self.cfg.domain_id, self.error)
            return
        self.state = "running"
        if self.dds.reader is not None:
            heading_topic = dds_topic(self.cfg.heading_topic, "")
            log.info("ros2: following the heading on %s (%s)", heading_topic, self.dds.msgs.ROS_NAMES[self.dds.heading_type])
        topics = ", ".join(self.topics.values())
        log.info("ros2: publishing on domain %d over %s: %s", self.cfg.domain_id, self.dds.where, topics)
        if self.mount_height_m <= 0 and (self.cfg.people_topic or self.cfg.detections_topic):
            unplaced = " and ".join(t for t in (self.cfg.people_topic, self.cfg.detections_topic) if t)
            log.warning(
                "ros2: mount.height_m is not set: nothing is published on %s (a position on the floor needs the camera's height)", unplaced
            )
        if self.network == "lan":
            log.warning("ros2: DDS is open to the network with no authentication: anyone there reads the tracks and may push a heading")
        self._thread.start()

    def stop(self, timeout: float = 3.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        self.dds.close()

    # -- what the loop calls ---------------------------------------------------------------------
    def offer(
        self,
        seq: int,
        captured_at: float,
        size: tuple[int, int],
        tracks: list[TrackReport],
        orientation: np.ndarray,
        uncertainty_deg: float,
        image: np.ndarray,
        now: float,
        position: tuple[float, float] | None = None,
    ) -> None:
        """One published update (``now``: monotonic); the panorama is kept only when a picture is due. ``position``:
        the camera's in the world (metres, x forward, y left); None: the pushed heading's, else 0, 0."""
        if self.state != "running":
            return
        picture = None
        hz = self.cfg.image_hz
        if hz > 0 and now >= self._next_image:
            period = 1.0 / hz
            late = now - self._next_image  # on time: the next one period after this one was due (the average rate holds)
            self._next_image = (now if late > period else self._next_image) + period
            picture = image
        if position is None:
            pushed = self.heading.position() if self.heading is not None else None
            position = (0.0, 0.0) if pushed is None else (float(pushed[0]), float(pushed[1]))
        C = np.array(orientation, dtype=np.float64)
        update = Ros2Update(
            seq, captured_at, size, list(tracks), C, float(uncertainty_deg), picture, (float(position[0]), float(position[1]))
        )
        with self._lock:
            if len(self._queue) >= self.cfg.queue:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(update)
        self._wake.set()

    # -- the publisher thread ---------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(timeout=0.5)
            self._wake.clear()
            while True:
                with self._lock:
                    if not self._queue:
                        break
                    update = self._queue.popleft()
                try:
                    self._send(update)
                except Exception as exc:  # one failed write must not end the thread
                    self._fail_once(f"publishing failed: {_describe(exc)}")

    def _send(self, u: Ros2Update) -> None:
        m, writers = self.dds.msgs, self.dds.writers
        sec, nanosec = to_stamp(u.captured_at)
        header = m.Header(m.Time(sec, nanosec), self.cfg.frame_id)
        tracks = m.PersonTrackArray(header, u.seq, u.size[0], u.size[1], [person_track(m, t) for t in u.tracks])
        writers["tracks"].write(tracks)
        self.tracks_sent += 1
        x, y, z, w = camera_to_ros(u.orientation)
        world = m.Header(m.Time(sec, nanosec), self.cfg.world_frame_id)
        writers["camera_orientation"].write(m.QuaternionStamped(world, m.Quaternion(x, y, z, w)))
        self.orientations_sent += 1
        people = writers.get("people")
        detections = writers.get("detections")
        if people is not None or detections is not None:
            floor = m.Header(m.Time(sec, nanosec), self.people_frame)
            if people is not None:
                people.write(people_message(m, floor, u.tracks))
                self.people_sent += 1
            if detections is not None:
                detections.write(detections_message(m, floor, u.tracks, self.person_height_m))
                self.detections_sent += 1
        tf = writers.get("tf")
        if tf is not None:
            pose = self.camera_pose(u)
            if pose is not None:
                (tx, ty, tz), q = pose
                parent = m.Header(m.Time(sec, nanosec), self.tf_parent)
                transform = m.Transform(m.Vector3(tx, ty, tz), m.Quaternion(*q))
                tf.write(m.TFMessage([m.TransformStamped(parent, self.cfg.frame_id, transform)]))
                self.transforms_sent += 1
        if u.image is not None:
            boxes = [t.box for t in u.tracks]
            picture = self.privacy.apply(u.image, u.orientation, u.uncertainty_deg, boxes)  # as service.pictures masks it
            ok, buf = cv2.imencode(".jpg", picture, [cv2.IMWRITE_JPEG_QUALITY, self.cfg.image_quality])
            if not ok:
                raise RuntimeError("JPEG encoding failed")
            writers["image/compressed"].write(m.CompressedImage(header, "jpeg", buf.tobytes()))
            self.images_sent += 1

    def camera_pose(self, u: Ros2Update) -> tuple[tuple[float, float, float], tuple[float, float, float, float]] | None:
        """The camera in ``tf_parent`` (REP-103 axes): translation (x, y, z) metres and rotation (x, y, z, w). In the
        world: the update's orientation at its position, mount.height_m up. In odom_frame: the latest Odometry's
        pose, mount.height_m above its floor; None without one, or with one older than ego.external_max_age_s."""
        z = self.mount_height_m
        if not self.cfg.odom_frame:
            return (u.position[0], u.position[1], z), camera_to_ros(u.orientation)
        odom = self.headings.odom_pose(u.captured_at)
        if odom is None:
            return None
        (x, y), q = odom
        return (x, y, z), q

    # -- figures ----------------------------------------------------------------------------------------
    def stats(self) -> Ros2Stats:
        with self._lock:
            queue = len(self._queue)
        return Ros2Stats(
            self.state,
            self.network,
            queue,
            self.tracks_sent,
            self.images_sent,
            self.orientations_sent,
            self.people_sent,
            self.transforms_sent,
            self.detections_sent,
            self.dropped,
            self.headings.received,
            self.headings.refused,
            self.error,
        )

    def _fail_once(self, text: str) -> None:
        if text != self.error:
            log.warning("ros2: %s", text)
        self.error = text


def _describe(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]
