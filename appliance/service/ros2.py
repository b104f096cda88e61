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

Where DDS is reachable (``dds_settings``): ``ros2.dds_config`` (a Cyclone DDS XML file of the user's own), else the
``CYCLONEDDS_URI`` environment variable (Cyclone's own way), else ``ros2.network``: ``loopback`` (the default,
``LOOPBACK_CONFIG``) or ``lan`` (Cyclone's default interface). DDS authenticates no one: on the LAN any participant in
the domain reads the tracks and pictures and can push a heading; the appliance does not set up DDS Security.
The configuration goes to this process's ``Domain`` of ``domain_id``, never to the environment.

``offer`` (the loop's thread) only appends to a bounded deque, the oldest dropped and counted; the publisher thread
masks and encodes the picture and writes. ``cyclonedds`` is imported in ``start``: a missing or broken DDS library
stops only this outlet (``/stats``: ``ros2_state`` failed, ``ros2_error``), never the daemon.
"""

from __future__ import annotations

import collections
import logging
import math
import os
import threading
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..config import PrivacyConfig, Ros2Config
from ..pipeline import TrackReport
from ..places.privacy import PrivacyMask
from ..rotation import camera_to_ros, matrix_to_ypr, ros_to_camera
from .heading import ExternalHeading

log = logging.getLogger(__name__)

#: a heading stamped further ahead than this is a wrong clock, not a fresh heading (as POST /ego)
MAX_FUTURE_S = 5.0
#: keep-last depths: ROS 2's default profile, its sensor-data profile, tf2's broadcaster
DEPTH, IMAGE_DEPTH, TF_DEPTH = 10, 5, 100
#: each Person's tags on /people (tagnames), in this order: the REP-103 bearing from the camera (degrees, counter-
#: clockwise in people_frame), the distance on the floor, the zones the person is in (comma-separated), one standard
#: deviation of the position (metres)
PEOPLE_TAGS = ("bearing_deg", "distance_m", "zones", "position_std_m")

#: Cyclone DDS on the loopback interface only (ros2.network "loopback"). Discovery is multicast on loopback where the
#: kernel loops it back (a participant configured with just the loopback interface finds it) and unicast to
#: 127.0.0.1 besides, at the well-known port of each participant index (ParticipantIndex auto), which finds a
#: participant that has multicast off (as a localhost-only ROS 2 node); data goes by unicast. A participant on
#: another interface is neither announced to nor answered: the locators announced are 127.0.0.1's.
LOOPBACK_CONFIG = (
    '<CycloneDDS><Domain id="any">'
    '<General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces><AllowMulticast>spdp</AllowMulticast></General>'
    '<Discovery><ParticipantIndex>auto</ParticipantIndex><Peers><Peer address="127.0.0.1"/></Peers></Discovery>'
    "</Domain></CycloneDDS>"
)


# -- frames and stamps ----------------------------------------------------------------------------------------------
def to_stamp(t: float) -> tuple[int, int]:
    """builtin_interfaces/Time (sec, nanosec) of a wall-clock time in seconds."""
    ns = round(t * 1e9)
    return ns // 1_000_000_000, ns % 1_000_000_000


def from_stamp(sec: int, nanosec: int) -> float:
    return sec + nanosec * 1e-9


def dds_topic(namespace: str, name: str) -> str:
    """The DDS topic of a ROS 2 topic: ``rt`` and the fully qualified name (``rt/appliance/tracks``)."""
    full = f"{namespace.rstrip('/')}/{name.strip('/')}" if name else namespace
    return "rt/" + full.strip("/")


# -- where DDS is reachable ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DdsSettings:
    """How the bridge's DDS domain is configured."""

    network: str  # /stats ros2_network: loopback, lan, dds_config, CYCLONEDDS_URI
    xml: str | None  # the Cyclone DDS configuration given to the domain; None: Cyclone's own (CYCLONEDDS_URI, defaults)
    description: str  # for the log


def dds_network(cfg: Ros2Config, environ: Mapping[str, str] | None = None) -> str:
    """Which configuration the bridge's domain gets: dds_config (ros2.dds_config), else CYCLONEDDS_URI (the
    environment's), else ros2.network (loopback, lan). /stats shows it as ros2_network."""
    env = os.environ if environ is None else environ
    if cfg.dds_config:
        return "dds_config"
    if env.get("CYCLONEDDS_URI", "").strip():
        return "CYCLONEDDS_URI"
    return cfg.network


def dds_settings(cfg: Ros2Config, environ: Mapping[str, str] | None = None) -> DdsSettings:
    """The configuration the bridge's domain gets (``dds_network``), ros2.dds_config's file read."""
    network = dds_network(cfg, environ)
    if network == "dds_config":
        path = Path(cfg.dds_config).expanduser()
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"ros2.dds_config {path}: {getattr(exc, 'strerror', None) or exc}") from None
        # the configuration crosses into Cyclone as ASCII: anything else as XML character references
        return DdsSettings(network, text.encode("ascii", "xmlcharrefreplace").decode("ascii"), f"ros2.dds_config {path}")
    if network == "CYCLONEDDS_URI":
        return DdsSettings(network, None, "the configuration in CYCLONEDDS_URI")
    if network == "lan":
        return DdsSettings(network, None, "Cyclone DDS's default interface (the LAN, no authentication)")
    return DdsSettings(network, LOOPBACK_CONFIG, "the loopback interface only")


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
    """Publisher thread and heading subscriber on one DDS participant; ``offer`` never blocks.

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
        # the latest accepted Odometry's pose (odom_frame): stamp, position (x, y), orientation (x, y, z, w)
        self._odom: tuple[float, tuple[float, float], tuple[float, float, float, float]] | None = None
        self.dropped = self.headings_received = self.headings_refused = 0
        self._thread = threading.Thread(target=self._run, name="ros2", daemon=True)
        self.network = dds_network(cfg)
        self._where = self.network
        self._domain: Any = None  # this process's domain with the chosen configuration; None: Cyclone's own
        self._participant: Any = None
        self._writers: dict[str, Any] = {}
        self._reader: Any = None
        self._msgs: Any = None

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

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        try:
            self._open()
        except Exception as exc:  # a missing or broken DDS library, no usable interface: only [ros2] stops
            self.state = "failed"
            self.error = _describe(exc)
            log.error("ros2: cannot start DDS (domain %d): %s; nothing is published over ROS 2", self.cfg.domain_id, self.error)
            return
        self.state = "running"
        topics = ", ".join(self.topics.values())
        log.info("ros2: publishing on domain %d over %s: %s", self.cfg.domain_id, self._where, topics)
        if self.mount_height_m <= 0 and (self.cfg.people_topic or self.cfg.detections_topic):
            unplaced = " and ".join(t for t in (self.cfg.people_topic, self.cfg.detections_topic) if t)
            log.warning(
                "ros2: mount.height_m is not set: nothing is published on %s (a position on the floor needs the camera's height)", unplaced
            )
        if self.network == "lan":
            log.warning("ros2: DDS is open to the network with no authentication: anyone there reads the tracks and may push a heading")
        self._thread.start()

    def _open(self) -> None:
        from cyclonedds.core import DDSException, Listener, Policy, Qos
        from cyclonedds.domain import Domain, DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic
        from cyclonedds.util import duration

        from . import ros2_msgs

        self._msgs = ros2_msgs
        xcdr1 = Policy.DataRepresentation(use_cdrv0_representation=True)
        reliable = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(DEPTH), xcdr1)
        best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(IMAGE_DEPTH), xcdr1)
        # /people as a social costmap layer subscribes (SensorDataQoS), /tf as tf2 broadcasts
        volatile = Policy.Durability.Volatile
        people = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(IMAGE_DEPTH), volatile, xcdr1)
        tf = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(TF_DEPTH), volatile, xcdr1)
        settings = dds_settings(self.cfg)
        self.network, self._where = settings.network, settings.description
        if settings.xml is not None:
            try:
                self._domain = Domain(self.cfg.domain_id, config=settings.xml)
            except DDSException as exc:
                # never fall back to another configuration: that could be the LAN
                if exc.code == DDSException.DDS_RETCODE_PRECONDITION_NOT_MET:
                    why = "the domain is already open in this process, with a configuration of its own"
                else:
                    why = f"Cyclone DDS refused the configuration (its log says why): {exc}"
                raise RuntimeError(f"cannot open DDS domain {self.cfg.domain_id} with {settings.description}: {why}") from None
        dp = self._participant = DomainParticipant(self.cfg.domain_id)
        kinds = {
            "tracks": (ros2_msgs.PersonTrackArray, reliable),
            "image/compressed": (ros2_msgs.CompressedImage, best_effort),
            "camera_orientation": (ros2_msgs.QuaternionStamped, reliable),
            "people": (ros2_msgs.People, people),
            "tf": (ros2_msgs.TFMessage, tf),
            "detections": (ros2_msgs.Detection3DArray, reliable),
        }
        for key, name in self.topics.items():
            cls, qos = kinds[key]
            self._writers[key] = DataWriter(dp, Topic(dp, name, cls), qos=qos)
        if self.cfg.heading_topic and self.heading is not None:
            cls = ros2_msgs.Odometry if self.cfg.heading_type == "odometry" else ros2_msgs.Imu
            topic = Topic(dp, dds_topic(self.cfg.heading_topic, ""), cls)
            qos = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(DEPTH))
            self._reader = DataReader(dp, topic, qos=qos, listener=Listener(on_data_available=self._on_heading))
            log.info("ros2: following the heading on %s (%s)", dds_topic(self.cfg.heading_topic, ""), ros2_msgs.ROS_NAMES[cls])

    def stop(self, timeout: float = 3.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        self._reader = None
        self._writers.clear()
        self._participant = None  # the DDS entities are deleted with their last reference
        self._domain = None  # and the domain after them (with anything else of this process still in it)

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
        m = self._msgs
        sec, nanosec = to_stamp(u.captured_at)
        header = m.Header(m.Time(sec, nanosec), self.cfg.frame_id)
        tracks = m.PersonTrackArray(header, u.seq, u.size[0], u.size[1], [person_track(m, t) for t in u.tracks])
        self._writers["tracks"].write(tracks)
        self.tracks_sent += 1
        x, y, z, w = camera_to_ros(u.orientation)
        world = m.Header(m.Time(sec, nanosec), self.cfg.world_frame_id)
        self._writers["camera_orientation"].write(m.QuaternionStamped(world, m.Quaternion(x, y, z, w)))
        self.orientations_sent += 1
        people = self._writers.get("people")
        detections = self._writers.get("detections")
        if people is not None or detections is not None:
            floor = m.Header(m.Time(sec, nanosec), self.people_frame)
            if people is not None:
                people.write(people_message(m, floor, u.tracks))
                self.people_sent += 1
            if detections is not None:
                detections.write(detections_message(m, floor, u.tracks, self.person_height_m))
                self.detections_sent += 1
        tf = self._writers.get("tf")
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
            self._writers["image/compressed"].write(m.CompressedImage(header, "jpeg", buf.tobytes()))
            self.images_sent += 1

    def camera_pose(self, u: Ros2Update) -> tuple[tuple[float, float, float], tuple[float, float, float, float]] | None:
        """The camera in ``tf_parent`` (REP-103 axes): translation (x, y, z) metres and rotation (x, y, z, w). In the
        world: the update's orientation at its position, mount.height_m up. In odom_frame: the latest Odometry's
        pose, mount.height_m above its floor; None without one, or with one older than ego.external_max_age_s."""
        z = self.mount_height_m
        if not self.cfg.odom_frame:
            return (u.position[0], u.position[1], z), camera_to_ros(u.orientation)
        odom = self._odom
        max_age = self.heading.max_age_s if self.heading is not None else math.inf
        if odom is None or abs(u.captured_at - odom[0]) > max_age:
            return None
        _, (x, y), q = odom
        return (x, y, z), q

    # -- the heading subscriber (Cyclone's listener thread) --------------------------------------------
    def _on_heading(self, reader: Any) -> None:
        for msg in reader.take(N=DEPTH):
            if not isinstance(msg, self._msgs.Odometry | self._msgs.Imu):
                continue  # an invalid sample (a writer gone) carries no data
            try:
                self._take_heading(msg, time.time())
            except Exception as exc:  # a malformed message must not end Cyclone's thread
                self.headings_refused += 1
                self._fail_once(f"heading refused: {_describe(exc)}")

    def _take_heading(self, msg: Any, now: float) -> None:
        assert self.heading is not None
        odometry = isinstance(msg, self._msgs.Odometry)
        q = msg.pose.pose.orientation if odometry else msg.orientation
        stamp = from_stamp(msg.header.stamp.sec, msg.header.stamp.nanosec) or now  # a zero stamp: now
        if stamp > now + MAX_FUTURE_S:
            raise ValueError(f"stamp {stamp:.3f} is {stamp - now:.1f} s in the future (the clocks disagree)")
        yaw, pitch, roll = matrix_to_ypr(ros_to_camera((q.x, q.y, q.z, q.w)))
        position = None
        if odometry:
            p = msg.pose.pose.position
            if math.isfinite(p.x) and math.isfinite(p.y):
                position = (float(p.x), float(p.y))  # REP-103's x forward, y left: the appliance's world position
        self.heading.push(yaw, pitch, roll, stamp, now, position)
        self.headings_received += 1
        if odometry and position is not None:  # only an accepted pose places the camera in odom_frame
            n = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
            self._odom = (stamp, position, (q.x / n, q.y / n, q.z / n, q.w / n))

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
            self.headings_received,
            self.headings_refused,
            self.error,
        )

    def _fail_once(self, text: str) -> None:
        if text != self.error:
            log.warning("ros2: %s", text)
        self.error = text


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


def _describe(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]
