"""ROS 2 over DDS: the messages' CDR against rosbags' own, a subscriber in another process, a heading over DDS, the
people on /people and the camera on /tf as a robot's navigation reads them.

Everything runs in a DDS domain of this test run's own, the service on its default configuration (the loopback
interface only: CYCLONEDDS_URI is cleared for this module) and the subscribers in other processes with the same
loopback configuration in their CYCLONEDDS_URI. What is not tested here: a ROS 2 node itself (rclpy,
rmw_cyclonedds): there is no ROS installation.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import socket
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from service_helpers import fast_config, fast_service, track_view, wait_for

from appliance.config import PrivacyConfig, PrivacySector, Ros2Config
from appliance.places.ground import Ground
from appliance.rotation import camera_to_ros, matrix_to_ypr, ros_to_camera, rotation_angle_deg, ypr_to_matrix
from appliance.service import ros2_msgs as m
from appliance.service.heading import ExternalHeading
from appliance.service.ros2 import (
    LOOPBACK_CONFIG,
    PEOPLE_TAGS,
    Ros2Bridge,
    Ros2Update,
    dds_network,
    dds_settings,
    dds_topic,
    from_stamp,
    to_stamp,
)

ROOT = Path(__file__).resolve().parents[1]
MSG_DIR = ROOT / "ros2" / "appliance_msgs" / "msg"
PEOPLE_MSG_DIR = ROOT / "ros2" / "people_msgs" / "msg"
#: vision_msgs 4.x (ROS 2 Humble, Jazzy), which rosbags' stores lack: the .msg definitions, comments left out
VISION_MSGS = {
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n",
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/Detection3D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\nvision_msgs/BoundingBox3D bbox\nstring id\n"
    ),
    "vision_msgs/msg/Detection3DArray": "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n",
}
LISTENER = ROOT / "tools" / "ros2_listen.py"
#: a DDS domain unlikely to be anyone else's: 100..199 by process
DOMAIN = 100 + os.getpid() % 100


@pytest.fixture(scope="module", autouse=True)
def service_on_its_default():
    """No CYCLONEDDS_URI in this process: the service chooses its own configuration (ros2.network)."""
    old = os.environ.pop("CYCLONEDDS_URI", None)
    yield
    if old is not None:
        os.environ["CYCLONEDDS_URI"] = old


def lan_address() -> str | None:
    """This host's address on the interface its default route leaves by (no packet is sent); None: no such route."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))
        except OSError:
            return None
        address = s.getsockname()[0]
    return None if address.startswith("127.") else address


def lan_config(address: str) -> str:
    """A participant on the LAN interface (multicast discovery, as Cyclone's default) that also sends its discovery to
    this host's LAN address: one trying hard to find the appliance."""
    return (
        f'<CycloneDDS><Domain id="any"><General><Interfaces><NetworkInterface address="{address}"/></Interfaces></General>'
        f'<Discovery><ParticipantIndex>auto</ParticipantIndex><Peers><Peer address="{address}"/></Peers></Discovery>'
        "</Domain></CycloneDDS>"
    )


@pytest.fixture(scope="module")
def typestore():
    """rosbags' definitions of the standard ROS 2 messages (tf2_msgs among them), the project's and people_msgs' from
    the .msg files shipped in ros2/, and vision_msgs' from :data:`VISION_MSGS`."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    assert "people_msgs/msg/People" not in store.types and "tf2_msgs/msg/TFMessage" in store.types
    types = {}
    for name in ("PersonTrack", "PersonTrackArray"):
        types.update(get_types_from_msg((MSG_DIR / f"{name}.msg").read_text(encoding="utf-8"), f"appliance_msgs/msg/{name}"))
    for name in ("Person", "People"):
        types.update(get_types_from_msg((PEOPLE_MSG_DIR / f"{name}.msg").read_text(encoding="utf-8"), f"people_msgs/msg/{name}"))
    for name, text in VISION_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def header(t=1797000000.123456789, frame="appliance_camera"):
    return m.Header(m.Time(*to_stamp(t)), frame)


def samples():
    """One message of every type the appliance sends or reads, with values that exercise alignment and arrays."""
    track = m.PersonTrack(7, -170.5, 12.25, 33.0, -4.5, 10.0, 30.0, [1270.0, 200.5, 40.0, 96.0], 0.875, 42, True, 2.5, -1.25, 3.0, 0.5, 0.1)
    no_ground = m.PersonTrack(id=8, yaw_deg=90.0, box=[1.0, 2.0, 3.0, 4.0], confidence=0.5, age=3)
    odom = m.Odometry(
        header(frame="odom"),
        "base_link",
        m.PoseWithCovariance(
            m.Pose(m.Point(1.5, -2.0, 0.25), m.Quaternion(0.0, 0.0, 0.38268343, 0.92387953)), [float(i) for i in range(36)]
        ),
        m.TwistWithCovariance(m.Twist(m.Vector3(0.5, 0.0, 0.0), m.Vector3(0.0, 0.0, -0.3)), [0.5] * 36),
    )
    imu = m.Imu(
        header(frame="imu_link"),
        m.Quaternion(0.1, -0.2, 0.3, 0.9273618),
        [0.01 * i for i in range(9)],
        m.Vector3(0.1, 0.2, 0.3),
        [0.0] * 9,
        m.Vector3(0.0, 0.0, 9.81),
        [1.0] * 9,
    )
    walker = m.Person(
        "7", m.Point(2.5, -0.5, 0.0), m.Point(0.3, -1.2, 0.0), 0.875, list(PEOPLE_TAGS), ["11.3", "2.55", "door,desk", "0.20"]
    )
    still = m.Person("8", m.Point(-1.0, 4.0, 0.0), m.Point(), 0.5, [], [])
    camera = m.TransformStamped(
        header(frame="appliance_world"),
        "appliance_camera",
        m.Transform(m.Vector3(1.5, -0.5, 1.25), m.Quaternion(0.0, 0.0, 0.2588190451, 0.9659258263)),
    )
    hypothesis = m.ObjectHypothesisWithPose(
        m.ObjectHypothesis("person", 0.875), m.PoseWithCovariance(m.Pose(m.Point(2.5, -0.5, 0.0)), [0.04] * 36)
    )
    box = m.BoundingBox3D(m.Pose(m.Point(2.5, -0.5, 0.85), m.Quaternion()), m.Vector3(0.45, 0.45, 1.7))
    detection = m.Detection3D(header(frame="appliance_world"), [hypothesis], box, "7")
    return [
        m.Time(5, 999_999_999),
        header(),
        m.Point(1.0, -2.0, 3.5),
        m.Vector3(-1.0, 0.0, 1e-9),
        m.Quaternion(0.0, 0.0, 0.70710678, 0.70710678),
        m.QuaternionStamped(header(frame="appliance_world"), m.Quaternion(0.1, 0.2, 0.3, 0.9273618)),
        m.Pose(m.Point(1.0, 2.0, 3.0), m.Quaternion()),
        odom,
        imu,
        m.CompressedImage(header(frame="x"), "jpeg", bytes(range(256)) * 3 + b"\xff\xd9"),
        track,
        m.PersonTrackArray(header(), 12345, 1920, 960, [track, no_ground]),
        m.PersonTrackArray(header(frame=""), 1, 640, 320, []),
        m.Transform(m.Vector3(1.0, 2.0, 3.0), m.Quaternion(0.0, 0.0, 0.70710678, 0.70710678)),
        camera,
        m.TFMessage([camera, dataclasses.replace(camera, child_frame_id="x")]),
        m.TFMessage([]),
        walker,
        m.People(header(frame="appliance_world"), [walker, still]),
        m.People(header(frame="odom"), []),
        m.ObjectHypothesis("person", 0.25),
        hypothesis,
        box,
        detection,
        m.Detection3DArray(header(frame="appliance_world"), [detection, dataclasses.replace(detection, results=[], id="")]),
        m.Detection3DArray(header(), []),
    ]


def same(idl, ros) -> None:
    """``idl`` (a cyclonedds dataclass) and ``ros`` (a rosbags message) hold the same values, field by field."""
    if dataclasses.is_dataclass(idl) and not isinstance(idl, type):
        for f in dataclasses.fields(idl):
            same(getattr(idl, f.name), getattr(ros, f.name))
    elif isinstance(idl, bytes | bytearray):
        assert bytes(np.asarray(ros, dtype=np.uint8)) == bytes(idl)
    elif isinstance(idl, list | tuple):
        assert len(idl) == len(ros)
        for a, b in zip(idl, ros):
            same(a, b)
    elif isinstance(idl, float):
        assert float(ros) == idl  # float64 both ways: exactly
    else:
        assert idl == ros


def to_rosbags(store, idl):
    """The rosbags message of the same values (built field by field from rosbags' own classes)."""
    if dataclasses.is_dataclass(idl) and not isinstance(idl, type):
        cls = store.types[m.ROS_NAMES[type(idl)]]
        return cls(**{f.name: to_rosbags(store, getattr(idl, f.name)) for f in dataclasses.fields(idl)})
    if isinstance(idl, bytes):
        return np.frombuffer(idl, dtype=np.uint8)
    if isinstance(idl, list) and idl and isinstance(idl[0], float):
        return np.array(idl, dtype=np.float64)
    if isinstance(idl, list):
        return [to_rosbags(store, v) for v in idl]
    return idl


# -- (a) the encoding, against an independent implementation ------------------------------------------------------
@pytest.mark.parametrize("msg", samples(), ids=lambda msg: m.ROS_NAMES[type(msg)])
def test_each_message_is_the_cdr_rosbags_reads_and_writes(typestore, msg):
    name = m.ROS_NAMES[type(msg)]
    raw = msg.serialize()
    assert raw[:4] == b"\x00\x01\x00\x00"  # plain CDR, little-endian: what ROS 2 sends
    same(msg, typestore.deserialize_cdr(raw, name))
    # the other way round: rosbags' bytes of the same values are the same bytes, and read back to the same message
    theirs = bytes(typestore.serialize_cdr(to_rosbags(typestore, msg), name))
    assert theirs == raw
    back = type(msg).deserialize(theirs)
    same(back if not isinstance(msg, m.CompressedImage) else dataclasses.replace(back, data=bytes(back.data)), to_rosbags(typestore, msg))


def test_the_types_carry_ros2_names():
    assert m.ROS_NAMES[m.Odometry] == "nav_msgs/msg/Odometry"
    assert m.PersonTrackArray.__idl_typename__ == "appliance_msgs::msg::dds_::PersonTrackArray_"
    assert m.People.__idl_typename__ == "people_msgs::msg::dds_::People_" and m.ROS_NAMES[m.People] == "people_msgs/msg/People"
    assert m.TFMessage.__idl_typename__ == "tf2_msgs::msg::dds_::TFMessage_"
    assert m.ROS_NAMES[m.Detection3DArray] == "vision_msgs/msg/Detection3DArray"
    assert dds_topic("/appliance", "tracks") == "rt/appliance/tracks"
    assert dds_topic("/robot1/appliance", "image/compressed") == "rt/robot1/appliance/image/compressed"
    assert dds_topic("/odom", "") == "rt/odom"
    with pytest.raises(Exception, match="ROS 2 name"):
        Ros2Config(namespace="/bad name")
    assert Ros2Config(heading_topic="odom").heading_topic == "/odom"
    # /people and /tf from the root, as nav2 and tf2 name them, whatever the namespace
    cfg = Ros2Config()
    assert (cfg.people_topic, cfg.tf_topic, cfg.detections_topic, cfg.odom_frame, cfg.people_frame) == ("/people", "/tf", "", "", "")
    assert Ros2Config(people_topic="robot1/people").people_topic == "/robot1/people"
    with pytest.raises(Exception, match="ROS 2 name"):
        Ros2Config(detections_topic="/people detections")
    with pytest.raises(Exception, match="tf2 frame id"):
        Ros2Config(people_frame="/map")
    with pytest.raises(Exception, match="heading_type odometry"):
        Ros2Config(odom_frame="odom", heading_topic="/imu", heading_type="imu")
    with pytest.raises(Exception, match="must differ"):
        Ros2Config(frame_id="odom", odom_frame="odom", heading_topic="/odom")
    bridge = Ros2Bridge(
        Ros2Config(namespace="/robot1/appliance", detections_topic="/appliance/people3d"), PrivacyConfig(), mount_height_m=1.0
    )
    assert (
        bridge.topics["people"] == "rt/people" and bridge.topics["tf"] == "rt/tf" and bridge.topics["detections"] == "rt/appliance/people3d"
    )
    assert bridge.topics["tracks"] == "rt/robot1/appliance/tracks"
    unplaced = Ros2Bridge(Ros2Config(detections_topic="/d"), PrivacyConfig())
    assert "people" not in unplaced.topics and "detections" not in unplaced.topics and unplaced.topics["tf"] == "rt/tf"


# -- frames ---------------------------------------------------------------------------------------------------------
def quat_z(deg):
    return (0.0, 0.0, math.sin(math.radians(deg) / 2), math.cos(math.radians(deg) / 2))


def quat_y(deg):
    return (0.0, math.sin(math.radians(deg) / 2), 0.0, math.cos(math.radians(deg) / 2))


def quat_x(deg):
    return (math.sin(math.radians(deg) / 2), 0.0, 0.0, math.cos(math.radians(deg) / 2))


@pytest.mark.parametrize(
    "q, ypr",
    [
        ((0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0)),
        (quat_z(90.0), (-90.0, 0.0, 0.0)),  # REP-103 yaw +90: turned left; the appliance's yaw is positive to the right
        (quat_z(-30.0), (30.0, 0.0, 0.0)),
        (quat_y(10.0), (0.0, -10.0, 0.0)),  # pitch about y (left) +: the nose goes down
        (quat_x(20.0), (0.0, 0.0, -20.0)),  # roll about x (forward) +: the right side goes down
    ],
)
def test_rep103_orientations_become_the_appliances(q, ypr):
    C = ros_to_camera(q)
    assert np.allclose(C, ypr_to_matrix(*ypr), atol=1e-9)
    assert np.allclose(camera_to_ros(C), q, atol=1e-9)
    # the robot's forward (x) is the camera's forward (z): at yaw -90 (left) it looks along the world's left (-x here)
    forward = C @ np.array([0.0, 0.0, 1.0])
    assert np.allclose(forward, ypr_to_matrix(ypr[0], ypr[1], 0.0)[:, 2], atol=1e-9)


def test_any_orientation_goes_there_and_back():
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        C = ros_to_camera(q)
        assert np.allclose(C.T @ C, np.eye(3), atol=1e-12)
        assert rotation_angle_deg(ros_to_camera(camera_to_ros(C)).T @ C) < 1e-6
    with pytest.raises(ValueError):
        ros_to_camera((0.0, 0.0, 0.0, 0.0))
    assert from_stamp(*to_stamp(1797000000.25)) == pytest.approx(1797000000.25, abs=1e-6)
    assert to_stamp(12.999999999999) == (13, 0)


# -- the publisher, without the network -------------------------------------------------------------------------------
class FakeWriter:
    def __init__(self):
        self.sent = []

    def write(self, msg):
        self.sent.append(msg)


def offline_bridge(cfg: Ros2Config, privacy: PrivacyConfig | None = None, **kwargs) -> Ros2Bridge:
    bridge = Ros2Bridge(cfg, privacy or PrivacyConfig(), **kwargs)
    bridge.dds.msgs = m
    bridge.dds.writers = {k: FakeWriter() for k in bridge.topics}
    bridge.state = "running"
    return bridge


def test_the_tracks_images_and_orientation_of_one_update():
    ground = Ground(2.0, -1.0, 2.5, -0.5, 2.2, 0.3, 10.0, 0.2, True, "feet")
    tracks = [track_view(4, yaw=-20.0, pitch=5.0, world_yaw=70.0, box=[10.0, 20.0, 30.0, 90.0], ground=ground), track_view(5)]
    bridge = offline_bridge(Ros2Config(enabled=True, image_hz=2.0, frame_id="cam"))
    image = np.full((320, 640, 3), 90, np.uint8)
    t0 = 1797000000.5
    for i in range(5):  # 10 updates a second for half a second: one picture at the start, the next due after 0.5 s
        bridge.offer(i + 1, t0 + 0.1 * i, (640, 320), tracks, ypr_to_matrix(90.0, 0.0, 0.0), 0.0, image, now=100.0 + 0.1 * i)
    bridge.offer(6, t0 + 0.5, (640, 320), tracks, ypr_to_matrix(90.0, 0.0, 0.0), 0.0, image, now=100.5)
    assert bridge.stats().queue == 6
    while bridge._queue:
        bridge._send(bridge._queue.popleft())
    sent = bridge.dds.writers["tracks"].sent
    assert [s.seq for s in sent] == [1, 2, 3, 4, 5, 6]
    first = sent[0]
    assert first.header.frame_id == "cam" and from_stamp(first.header.stamp.sec, first.header.stamp.nanosec) == pytest.approx(t0, abs=1e-6)
    assert (first.image_width, first.image_height) == (640, 320)
    a, b = first.tracks
    assert (a.id, a.yaw_deg, a.pitch_deg, a.world_yaw_deg, a.box) == (4, -20.0, 5.0, 70.0, [10.0, 20.0, 30.0, 90.0])
    assert a.has_ground and (a.x_m, a.y_m, a.world_x_m, a.world_y_m, a.ground_uncertainty_m) == (2.0, -1.0, 2.5, -0.5, 0.2)
    assert not b.has_ground and b.x_m == 0.0
    images = bridge.dds.writers["image/compressed"].sent
    assert len(images) == 2 and images[0].format == "jpeg"
    assert cv2.imdecode(np.frombuffer(images[0].data, np.uint8), cv2.IMREAD_COLOR).shape == (320, 640, 3)
    (q,) = {
        tuple(round(v, 9) for v in (o.quaternion.x, o.quaternion.y, o.quaternion.z, o.quaternion.w))
        for o in bridge.dds.writers["camera_orientation"].sent
    }
    assert np.allclose(q, quat_z(-90.0), atol=1e-8)  # the camera turned right 90: REP-103 yaw -90
    assert bridge.dds.writers["camera_orientation"].sent[0].header.frame_id == "appliance_world"


def test_the_published_picture_is_the_privacy_masked_one():
    privacy = PrivacyConfig(sectors=[PrivacySector(yaw_deg=(-180.0, 0.0), frame="camera")], color=(0, 0, 255))
    bridge = offline_bridge(Ros2Config(enabled=True, image_hz=5.0, image_quality=95), privacy)
    image = np.full((320, 640, 3), 200, np.uint8)
    bridge.offer(1, 1797000000.0, (640, 320), [], np.eye(3), 0.0, image, now=1.0)
    bridge._send(bridge._queue.popleft())
    (msg,) = bridge.dds.writers["image/compressed"].sent
    out = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR).astype(int)
    assert np.abs(out[40:280, 20:300] - (0, 0, 255)).max() < 16  # the left half (yaw -180..0): filled
    assert np.abs(out[40:280, 340:620] - 200).max() < 16  # the right half: as it was
    assert image.min() == 200  # the frame itself is not touched


def test_a_full_queue_drops_the_oldest_and_counts():
    bridge = offline_bridge(Ros2Config(enabled=True, queue=3, image_hz=0.0))
    for i in range(5):
        bridge.offer(i + 1, 1797000000.0 + i, (64, 32), [], np.eye(3), 0.0, np.zeros((32, 64, 3), np.uint8), now=float(i))
    assert [u.seq for u in bridge._queue] == [3, 4, 5] and bridge.dropped == 2
    assert all(u.image is None for u in bridge._queue)  # image_hz 0: no pictures
    assert bridge.stats().as_dict()["ros2_dropped"] == 2


# -- /people, /tf and the detections, without the network --------------------------------------------------------------
#: a walker 3 m ahead-right of a camera that stands at (1.5, -0.5) turned 30 degrees right, moving at 1.25 m/s
WALKER = Ground(2.6, -1.5, 4.0, -2.0, 3.0, 1.25, 90.0, 0.2, True, "feet")


def walker_tracks():
    return [
        track_view(4, world_yaw=30.0, width_deg=8.0, confidence=0.875, ground=WALKER, zones={"door": 1.5, "aisle": 0.5}),
        track_view(5, world_yaw=-100.0, confidence=0.5),  # no floor position: not on /people
    ]


def send_one(bridge, tracks, orientation=None, position=None, t=1797000000.5):
    C = ypr_to_matrix(30.0, 0.0, 0.0) if orientation is None else orientation
    bridge.offer(1, t, (640, 320), tracks, C, 0.0, np.zeros((320, 640, 3), np.uint8), now=1.0, position=position)
    bridge._send(bridge._queue.popleft())


def test_each_shown_track_on_the_floor_is_one_person_on_people():
    bridge = offline_bridge(Ros2Config(enabled=True, image_hz=0.0), mount_height_m=1.25)
    send_one(bridge, walker_tracks(), position=(1.5, -0.5))
    (people,) = bridge.dds.writers["people"].sent
    assert people.header.frame_id == "appliance_world" and from_stamp(
        people.header.stamp.sec, people.header.stamp.nanosec
    ) == pytest.approx(1797000000.5, abs=1e-6)
    (p,) = people.people
    assert p.name == "4" and p.reliability == 0.875
    assert (p.position.x, p.position.y, p.position.z) == (4.0, -2.0, 0.0)  # the world's floor position
    # heading 90: moving to the world's right, REP-103's -y
    assert (p.velocity.x, p.velocity.y, p.velocity.z) == pytest.approx((0.0, -1.25, 0.0), abs=1e-12)
    assert list(p.tagnames) == ["bearing_deg", "distance_m", "zones", "position_std_m"]
    assert list(p.tags) == ["-30.0", "3.00", "aisle,door", "0.20"]  # 30 right: REP-103's -30
    assert bridge.stats().as_dict()["ros2_people_sent"] == 1
    lost = track_view(6, ground=dataclasses.replace(WALKER, world_x_m=math.nan))  # a floor position that is no number
    send_one(bridge, [lost, *walker_tracks()], position=(1.5, -0.5))
    assert [p.name for p in bridge.dds.writers["people"].sent[-1].people] == ["4"]
    # the PersonTrackArray stays the full record: both tracks
    assert [t.id for t in bridge.dds.writers["tracks"].sent[0].tracks] == [4, 5]
    # people_frame, else odom_frame, names the positions' frame
    odom = offline_bridge(Ros2Config(enabled=True, odom_frame="odom", heading_topic="/odom"), mount_height_m=1.25)
    assert odom.people_frame == "odom" and odom.tf_parent == "odom"
    assert offline_bridge(Ros2Config(enabled=True, people_frame="map"), mount_height_m=1.0).people_frame == "map"


def test_without_the_mount_height_nothing_goes_on_people_and_the_log_says_so_once(caplog):
    bridge = Ros2Bridge(
        Ros2Config(enabled=True, domain_id=DOMAIN, namespace=f"/unplaced_{os.getpid()}", detections_topic="/d"), PrivacyConfig()
    )
    with caplog.at_level(logging.WARNING, logger="appliance.service.ros2"):
        bridge.start()
        try:
            assert bridge.state == "running" and set(bridge.dds.writers) == {"tracks", "image/compressed", "camera_orientation", "tf"}
            for i in range(3):
                bridge.offer(
                    i + 1, 1797000000.0 + i, (640, 320), walker_tracks(), np.eye(3), 0.0, np.zeros((320, 640, 3), np.uint8), now=float(i)
                )
            assert wait_for(lambda: bridge.transforms_sent == 3, timeout=10)
        finally:
            bridge.stop()
    said = [r.getMessage() for r in caplog.records if "mount.height_m" in r.getMessage()]
    assert len(said) == 1 and "/people" in said[0] and "/d" in said[0]
    assert bridge.people_sent == bridge.detections_sent == 0
    assert bridge.camera_pose(Ros2Update(1, 0.0, (1, 1), [], np.eye(3), 0.0, None))[0] == (0.0, 0.0, 0.0)  # z 0 without a height


def test_tf_places_the_camera_in_the_world_at_its_orientation_position_and_height():
    heading = ExternalHeading(max_age_s=1.0)
    bridge = offline_bridge(
        Ros2Config(enabled=True, image_hz=0.0, frame_id="cam", world_frame_id="world"), heading=heading, mount_height_m=1.25
    )
    C = ypr_to_matrix(30.0, -5.0, 2.0)
    send_one(bridge, [], orientation=C)  # nothing pushed: at the world's origin
    send_one(bridge, [], orientation=C, position=(1.5, -0.5))
    heading.push(0.0, 0.0, 0.0, time.time(), time.time(), (3.0, 4.0))
    send_one(bridge, [], orientation=C)  # no position given: the pushed heading's
    sent = bridge.dds.writers["tf"].sent
    assert len(sent) == 3 and bridge.transforms_sent == 3
    for msg, (x, y) in zip(sent, [(0.0, 0.0), (1.5, -0.5), (3.0, 4.0)]):
        (t,) = msg.transforms
        assert (t.header.frame_id, t.child_frame_id) == ("world", "cam")
        tr, q = t.transform.translation, t.transform.rotation
        assert (tr.x, tr.y, tr.z) == (x, y, 1.25)
        assert (q.x, q.y, q.z, q.w) == pytest.approx(camera_to_ros(C), abs=1e-12)  # as camera_orientation has it
    orientation = bridge.dds.writers["camera_orientation"].sent[0].quaternion
    assert (orientation.x, orientation.y, orientation.z, orientation.w) == pytest.approx(camera_to_ros(C), abs=1e-12)
    # turned 30 right (the appliance's yaw +30): REP-103 yaw -30 about z up
    assert np.allclose(camera_to_ros(ypr_to_matrix(30.0, 0.0, 0.0)), quat_z(-30.0), atol=1e-12)


def test_with_odom_frame_tf_places_the_camera_at_the_latest_odometry():
    heading = ExternalHeading(max_age_s=0.5)
    cfg = Ros2Config(enabled=True, image_hz=0.0, odom_frame="odom", heading_topic="/odom")
    bridge = offline_bridge(cfg, heading=heading, mount_height_m=0.8)
    now = time.time()
    send_one(bridge, [], t=now)
    assert bridge.dds.writers["tf"].sent == []  # no Odometry yet: nowhere to place it
    pose = m.Pose(m.Point(2.0, 1.0, 0.1), m.Quaternion(0.0, 0.0, 2 * 0.38268343, 2 * 0.92387953))  # 45 left, not normalised
    bridge.headings.take(m.Odometry(m.Header(m.Time(*to_stamp(now - 0.05)), "odom"), "base_link", m.PoseWithCovariance(pose)), now)
    send_one(bridge, walker_tracks(), t=now, orientation=np.eye(3))  # the update's own orientation is not used
    (msg,) = bridge.dds.writers["tf"].sent
    (t,) = msg.transforms
    assert (t.header.frame_id, t.child_frame_id) == ("odom", "appliance_camera")
    tr, q = t.transform.translation, t.transform.rotation
    assert (tr.x, tr.y, tr.z) == (2.0, 1.0, 0.8)  # the floor of odom is z 0
    assert (q.x, q.y, q.z, q.w) == pytest.approx(quat_z(45.0), abs=1e-8) and math.isclose(math.hypot(q.x, q.y, q.z, q.w), 1.0)
    assert bridge.dds.writers["people"].sent[-1].header.frame_id == "odom"
    send_one(bridge, [], t=now + 2.0)  # the Odometry is stale by then
    assert len(bridge.dds.writers["tf"].sent) == 1


def test_the_detections_are_the_people_as_boxes_on_the_floor():
    bridge = offline_bridge(Ros2Config(enabled=True, image_hz=0.0, detections_topic="/people3d"), mount_height_m=1.25, person_height_m=1.8)
    send_one(bridge, walker_tracks())
    (array,) = bridge.dds.writers["detections"].sent
    (d,) = array.detections
    assert array.header.frame_id == d.header.frame_id == "appliance_world" and d.id == "4"
    (h,) = d.results
    assert (h.hypothesis.class_id, h.hypothesis.score) == ("person", 0.875)
    assert (h.pose.pose.position.x, h.pose.pose.position.y, h.pose.pose.position.z) == (4.0, -2.0, 0.0)
    assert h.pose.covariance[0] == h.pose.covariance[7] == pytest.approx(0.04)
    c, size = d.bbox.center.position, d.bbox.size
    assert (c.x, c.y, c.z) == (4.0, -2.0, 0.9)  # standing on the floor
    width = 2 * 3.0 * math.tan(math.radians(4.0))  # 8 degrees wide at 3 m
    assert (size.x, size.y, size.z) == pytest.approx((width, width, 1.8))
    assert bridge.stats().detections_sent == 1


def test_people_and_tf_of_an_update_are_the_bytes_rosbags_writes(typestore):
    """What the bridge sends, against rosbags' serialisation of the same content built from rosbags' own classes."""
    bridge = offline_bridge(Ros2Config(enabled=True, image_hz=0.0), mount_height_m=1.25)
    C = ypr_to_matrix(30.0, 0.0, 0.0)
    send_one(bridge, walker_tracks(), orientation=C, position=(1.5, -0.5), t=1797000000.25)
    T = typestore.types
    sec, nanosec = to_stamp(1797000000.25)
    stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
    Point = T["geometry_msgs/msg/Point"]
    person = T["people_msgs/msg/Person"](
        name="4",
        position=Point(x=4.0, y=-2.0, z=0.0),
        velocity=Point(x=1.25 * math.cos(math.pi / 2), y=-1.25, z=0.0),
        reliability=0.875,
        tagnames=["bearing_deg", "distance_m", "zones", "position_std_m"],
        tags=["-30.0", "3.00", "aisle,door", "0.20"],
    )
    people = T["people_msgs/msg/People"](header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="appliance_world"), people=[person])
    (sent,) = bridge.dds.writers["people"].sent
    assert sent.serialize() == bytes(typestore.serialize_cdr(people, "people_msgs/msg/People"))
    x, y, z, w = quat_z(-30.0)
    transform = T["geometry_msgs/msg/TransformStamped"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="appliance_world"),
        child_frame_id="appliance_camera",
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=1.5, y=-0.5, z=1.25),
            rotation=T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
        ),
    )
    (tf,) = bridge.dds.writers["tf"].sent
    theirs = typestore.deserialize_cdr(tf.serialize(), "tf2_msgs/msg/TFMessage")  # the rotation: equal to rounding
    (got,) = theirs.transforms
    assert (got.header.frame_id, got.child_frame_id) == ("appliance_world", "appliance_camera")
    r = got.transform.rotation
    assert (r.x, r.y, r.z, r.w) == pytest.approx((x, y, z, w), abs=1e-12)
    transform.transform.rotation = r
    assert tf.serialize() == bytes(typestore.serialize_cdr(T["tf2_msgs/msg/TFMessage"](transforms=[transform]), "tf2_msgs/msg/TFMessage"))


# -- (b) a subscriber in another process --------------------------------------------------------------------------------
def listener(topics, seconds=20.0, count=0, dds=LOOPBACK_CONFIG):
    """tools/ros2_listen.py in a process of its own, with ``dds`` as its Cyclone DDS configuration (CYCLONEDDS_URI)."""
    cmd = [sys.executable, str(LISTENER), "--domain", str(DOMAIN), "--seconds", str(seconds), "--count", str(count)]
    for t in topics:
        cmd += ["--topic", t]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]), "CYCLONEDDS_URI": dds}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    assert json.loads(proc.stdout.readline()) == {"ready": True}, proc.stderr.read()
    return proc


def test_a_second_process_receives_the_tracks_while_the_service_runs():
    """The service on its default (loopback only); a subscriber on loopback gets every update, one on the LAN none."""
    ns = f"/appliance_test_{os.getpid()}"
    topics = [f"rt{ns}/tracks", f"rt{ns}/image/compressed", f"rt{ns}/camera_orientation"]
    proc = listener(topics, seconds=30.0, count=400)
    lan = lan_address()
    outsider = listener([f"rt{ns}/tracks"], seconds=8.0, dds=lan_config(lan)) if lan else None
    cfg = fast_config(ros2={"enabled": True, "domain_id": DOMAIN, "namespace": ns, "image_hz": 5.0})
    assert cfg.ros2.network == "loopback" and cfg.ros2.dds_config == ""
    svc = fast_service(cfg)
    svc.start()
    try:
        out, err = proc.communicate(timeout=40)
        outside = outsider.communicate(timeout=30) if outsider else None
        st = svc.stats().as_dict()
    finally:
        svc.stop()
    if outside is not None:
        # the whole while the service published: nothing reached a participant on the LAN interface
        got = [json.loads(line) for line in outside[0].splitlines()]
        assert got[-1]["done"] and got[-1]["received"] == 0, (lan, outside[1])
    assert st["ros2_network"] == "loopback"
    lines = [json.loads(line) for line in out.splitlines()]
    assert lines[-1]["done"], err
    tracks = [x for x in lines if x.get("topic", "").endswith("/tracks")]
    images = [x for x in lines if x.get("topic", "").endswith("/image/compressed")]
    turns = [x for x in lines if x.get("topic", "").endswith("/camera_orientation")]
    assert len(tracks) >= 30 and images and turns
    seqs = [x["seq"] for x in tracks]
    stamps = [x["stamp"] for x in tracks]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)  # reliable, in order, none twice
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert all(0 <= x["received"] - x["stamp"] < 5.0 for x in tracks)
    assert all(x["frame_id"] == "appliance_camera" for x in tracks) and turns[0]["frame_id"] == "appliance_world"
    assert any(x["tracks"] > 0 for x in tracks)  # the synthetic scene's walkers
    assert images[0]["format"] == "jpeg" and images[0]["bytes"] > 1000
    assert st["ros2_state"] == "running" and st["ros2_tracks_sent"] >= len(tracks) and st["ros2_images_sent"] >= len(images)


def test_opened_to_the_lan_by_its_own_dds_config_the_same_participant_on_the_lan_receives_the_tracks(tmp_path):
    """The other side of the test above: that LAN participant does find a service on the LAN interface (given by
    ros2.dds_config, which wins over ros2.network and CYCLONEDDS_URI)."""
    lan = lan_address()
    if lan is None:
        pytest.skip("no interface besides loopback")
    own = tmp_path / "cyclonedds.xml"
    own.write_text(lan_config(lan), encoding="utf-8")
    ns = f"/appliance_lan_{os.getpid()}"
    proc = listener([f"rt{ns}/tracks"], seconds=20.0, count=20, dds=lan_config(lan))
    ros2 = {"enabled": True, "domain_id": DOMAIN, "namespace": ns, "image_hz": 0.0, "dds_config": str(own)}
    svc = fast_service(fast_config(ros2=ros2))
    svc.start()
    try:
        out, err = proc.communicate(timeout=30)
        st = svc.stats().as_dict()
    finally:
        svc.stop()
    lines = [json.loads(line) for line in out.splitlines()]
    assert lines[-1]["done"] and lines[-1]["received"] >= 20, err
    assert st["ros2_network"] == "dds_config" and st["ros2_state"] == "running"


#: a subscriber in a process of its own to /people, as nav2_social_costmap_plugin's (SensorDataQoS: best effort, keep
#: last 5, volatile), and to /tf, as tf2's listener (reliable, keep last 100, volatile); one JSON line per message,
#: each with the QoS the writer announced
ROBOT_LISTENER = r"""
import json, sys, time
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration
from appliance.service import ros2_msgs as m

domain, people_topic, tf_topic, seconds, count = int(sys.argv[1]), sys.argv[2], sys.argv[3], float(sys.argv[4]), int(sys.argv[5])
dp = DomainParticipant(domain)
sensor = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5), Policy.Durability.Volatile)
tf2 = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(100), Policy.Durability.Volatile)
readers = {"people": DataReader(dp, Topic(dp, people_topic, m.People), qos=sensor), "tf": DataReader(dp, Topic(dp, tf_topic, m.TFMessage), qos=tf2)}
print(json.dumps({"ready": True}), flush=True)


def writer_qos(reader):
    out = []
    for handle in reader.get_matched_publications():
        qos = reader.get_matched_publication_data(handle).qos
        out.append({"reliable": qos[Policy.Reliability] != Policy.Reliability.BestEffort, "depth": qos[Policy.History].depth})
    return out


got = {"people": 0, "tf": 0}
end = time.monotonic() + seconds
while time.monotonic() < end and min(got.values()) < count:
    for key, reader in readers.items():
        for msg in reader.take(N=100):
            if not hasattr(msg, "transforms" if key == "tf" else "people"):
                continue  # an invalid sample (the writer gone)
            if key == "people":
                line = {"frame_id": msg.header.frame_id, "people": [[p.name, p.position.x, p.position.y, p.position.z, p.reliability] for p in msg.people]}
            else:
                line = {"transforms": [[t.header.frame_id, t.child_frame_id, t.transform.translation.z, t.transform.rotation.x,
                        t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w] for t in msg.transforms]}
            if got[key] == 0:
                line["writer_qos"] = writer_qos(reader)
            print(json.dumps({"topic": key, **line}), flush=True)
            if key == "tf" or msg.people:
                got[key] += 1
    time.sleep(0.01)
print(json.dumps({"done": True, **got}), flush=True)
"""


def robot_listener(people_topic, tf_topic, seconds=30.0, count=20):
    """:data:`ROBOT_LISTENER` in another process on loopback (the module's LOOPBACK_CONFIG in its CYCLONEDDS_URI)."""
    cmd = [sys.executable, "-c", ROBOT_LISTENER, str(DOMAIN), people_topic, tf_topic, str(seconds), str(count)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]), "CYCLONEDDS_URI": LOOPBACK_CONFIG}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    assert json.loads(proc.stdout.readline()) == {"ready": True}, proc.stderr.read()
    return proc


def robot_lines(out: str, err: str) -> tuple[list[dict], list[dict], dict]:
    lines = [json.loads(line) for line in out.splitlines()]
    assert lines and lines[-1].get("done"), err
    return [x for x in lines if x.get("topic") == "people"], [x for x in lines if x.get("topic") == "tf"], lines[-1]


def check_robot_view(people, tf, done, height_m, count):
    """What a robot's navigation needs: People with names and finite floor positions in a frame, the camera on /tf."""
    assert done["people"] >= count and done["tf"] >= count
    assert people[0]["writer_qos"] == [{"reliable": False, "depth": 5}]  # best effort, keep last 5
    assert tf[0]["writer_qos"] == [{"reliable": True, "depth": 100}]
    placed = [p for x in people for p in x["people"]]
    assert placed and all(x["frame_id"] == "appliance_world" for x in people)
    for name, px, py, pz, reliability in placed:
        assert name.isdigit() and math.isfinite(px) and math.isfinite(py) and pz == 0.0 and 0.0 <= reliability <= 1.0
    for x in tf:
        ((parent, child, z, *q),) = x["transforms"]
        assert (parent, child, z) == ("appliance_world", "appliance_camera", height_m)
        assert math.isclose(math.hypot(*q), 1.0, abs_tol=1e-9)


def test_a_second_process_reads_people_and_tf_with_the_qos_of_a_social_layer_and_of_tf2():
    """The bridge on real DDS (loopback), fed updates here; a robot-side subscriber in another process."""
    people_topic, tf_topic = f"/people_test_{os.getpid()}", f"/tf_test_{os.getpid()}"
    proc = robot_listener(dds_topic(people_topic, ""), dds_topic(tf_topic, ""))
    cfg = Ros2Config(
        enabled=True,
        domain_id=DOMAIN,
        namespace=f"/people_bridge_{os.getpid()}",
        image_hz=0.0,
        people_topic=people_topic,
        tf_topic=tf_topic,
    )
    bridge = Ros2Bridge(cfg, PrivacyConfig(), mount_height_m=1.25)
    bridge.start()
    try:
        assert bridge.state == "running", bridge.error
        image, seq, end = np.zeros((32, 64, 3), np.uint8), 0, time.monotonic() + 40.0
        while proc.poll() is None and time.monotonic() < end:
            seq += 1
            bridge.offer(
                seq, time.time(), (64, 32), walker_tracks(), ypr_to_matrix(30.0, 0.0, 0.0), 0.0, image, time.monotonic(), (1.5, -0.5)
            )
            time.sleep(0.05)
        out, err = proc.communicate(timeout=30)
    finally:
        bridge.stop()
        if proc.poll() is None:
            proc.kill()
    people, tf, done = robot_lines(out, err)
    check_robot_view(people, tf, done, 1.25, 20)
    assert {p[0] for x in people for p in x["people"]} == {"4"}  # the track without a floor position is not there
    assert people[-1]["people"][0][1:4] == [4.0, -2.0, 0.0]
    ((_, _, _, *q),) = tf[-1]["transforms"]
    assert q == pytest.approx(quat_z(-30.0), abs=1e-9)


def test_a_second_process_reads_people_and_tf_while_the_service_runs():
    """The daemon with mount.height_m: its synthetic walkers on /people, the camera on /tf."""
    people_topic, tf_topic = f"/people_svc_{os.getpid()}", f"/tf_svc_{os.getpid()}"
    proc = robot_listener(dds_topic(people_topic, ""), dds_topic(tf_topic, ""), seconds=30.0, count=20)
    ros2 = {
        "enabled": True,
        "domain_id": DOMAIN,
        "namespace": f"/people_svc_{os.getpid()}",
        "image_hz": 0.0,
        "people_topic": people_topic,
        "tf_topic": tf_topic,
    }
    svc = fast_service(fast_config(ros2=ros2, mount={"height_m": 1.2}))
    svc.start()
    try:
        out, err = proc.communicate(timeout=60)
        st = svc.stats().as_dict()
    finally:
        svc.stop()
        if proc.poll() is None:
            proc.kill()
    people, tf, done = robot_lines(out, err)
    check_robot_view(people, tf, done, 1.2, 20)
    assert st["ros2_people_sent"] >= len(people) and st["ros2_transforms_sent"] >= len(tf)


# -- (c) a heading over DDS --------------------------------------------------------------------------------------------------
def test_odometry_over_dds_turns_the_camera_and_moves_it():
    from cyclonedds.core import Policy, Qos
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    topic = f"/odom_test_{os.getpid()}"
    cfg = fast_config(
        ros2={"enabled": True, "domain_id": DOMAIN, "namespace": f"/heading_test_{os.getpid()}", "heading_topic": topic, "image_hz": 0.0},
        ego={"external_max_age_s": 0.5},
    )
    svc = fast_service(cfg)
    svc.start()
    dp = DomainParticipant(DOMAIN)
    writer = DataWriter(dp, Topic(dp, dds_topic(topic, ""), m.Odometry), qos=Qos(Policy.Reliability.Reliable(duration(milliseconds=100))))

    def send(yaw_left_deg, x, y):
        pose = m.Pose(m.Point(x, y, 0.0), m.Quaternion(*quat_z(yaw_left_deg)))
        writer.write(m.Odometry(m.Header(m.Time(*to_stamp(time.time())), "odom"), "base_link", m.PoseWithCovariance(pose)))

    def turned(yaw_deg):
        pub = svc.published
        return pub is not None and svc.attitude_source == "pushed" and abs(matrix_to_ypr(pub.result.ego.orientation)[0] - yaw_deg) < 0.5

    try:
        end = time.monotonic() + 10.0
        while time.monotonic() < end and not turned(-90.0):
            send(90.0, 2.0, 1.0)  # the robot turned left 90 and stands 2 m forward, 1 m left of where it began
            time.sleep(0.05)
        assert turned(-90.0)
        assert svc.published.result.ego.source == "external"
        assert svc.published.result.position == pytest.approx((2.0, 1.0))
        end = time.monotonic() + 10.0
        while time.monotonic() < end and not turned(45.0):
            send(-45.0, 2.0, 1.0)  # now 45 to the right
            time.sleep(0.05)
        assert turned(45.0)
        st = svc.stats().as_dict()
        assert st["ros2_headings_received"] > 0 and st["external_headings"] >= st["ros2_headings_received"]
        # the robot falls silent: the heading goes stale and the image estimate takes over, as with POST /ego
        assert wait_for(lambda: svc.attitude_source is None, timeout=3)
    finally:
        svc.stop()


def test_an_imu_heading_and_bad_ones(monkeypatch):
    from appliance.service.heading import ExternalHeading

    heading = ExternalHeading(max_age_s=1.0)
    bridge = Ros2Bridge(Ros2Config(enabled=True, heading_topic="/imu", heading_type="imu"), PrivacyConfig(), heading)
    now = time.time()
    bridge.headings.take(m.Imu(m.Header(m.Time(*to_stamp(now - 0.1))), m.Quaternion(*quat_z(30.0))), now)
    assert heading.latest.yaw_deg == pytest.approx(-30.0) and heading.latest.timestamp == pytest.approx(now - 0.1, abs=1e-6)
    assert heading.position() is None  # an IMU says nothing of where the robot is
    bridge.headings.take(m.Imu(m.Header(), m.Quaternion(*quat_z(-10.0))), now)  # a zero stamp: now
    assert heading.latest.timestamp == now and heading.latest.yaw_deg == pytest.approx(10.0)
    bad = [
        m.Imu(m.Header(m.Time(*to_stamp(now + 60.0))), m.Quaternion(*quat_z(5.0))),  # a wrong clock
        m.Imu(m.Header(), m.Quaternion(0.0, 0.0, 0.0, 0.0)),  # not a rotation
    ]
    bridge.headings.take_all(bad)  # as the reader's listener hands them over
    assert bridge.headings.refused == 2 and bridge.headings.received == 2 and "heading refused" in bridge.error
    assert bridge.stats().headings_refused == 2 and bridge.stats().headings_received == 2


def test_a_heading_over_ros2_that_jumps_is_refused_and_counted_as_post_ego_does():
    heading = ExternalHeading(max_age_s=0.5, max_rate_deg_s=720.0)
    bridge = Ros2Bridge(Ros2Config(enabled=True, heading_topic="/odom"), PrivacyConfig(), heading)
    now = time.time()

    def odom(t, yaw_left_deg):
        pose = m.Pose(m.Point(1.0, 2.0, 0.0), m.Quaternion(*quat_z(yaw_left_deg)))
        return m.Odometry(m.Header(m.Time(*to_stamp(t)), "odom"), "base_link", m.PoseWithCovariance(pose))

    # 10 deg in 50 ms (200 deg/s), then 170 deg in 10 ms: the second refused; then 20 deg in 0.1 s from the first
    bridge.headings.take_all([odom(now - 0.3, 0.0), odom(now - 0.25, 10.0), odom(now - 0.24, 180.0), odom(now - 0.15, 30.0)])
    assert bridge.headings.received == 3 and bridge.headings.refused == 1 and heading.refused_jumps == 1
    assert "max_rate_deg_s" in bridge.error and heading.latest.yaw_deg == pytest.approx(-30.0)
    # a robot re-localised after more than ego.external_max_age_s: its new heading is taken as it is
    bridge.headings.take_all([odom(now + 0.5, -150.0)])
    assert heading.latest.yaw_deg == pytest.approx(150.0) and heading.refused_jumps == 1 and bridge.headings.received == 4


# -- where DDS is reachable ----------------------------------------------------------------------------------------------------
def test_the_default_dds_configuration_names_only_the_loopback_interface(tmp_path):
    settings = dds_settings(Ros2Config(), environ={})
    assert (settings.network, settings.xml) == ("loopback", LOOPBACK_CONFIG)
    domain = ET.fromstring(settings.xml).find("Domain")
    assert [dict(e.attrib) for e in domain.iter("NetworkInterface")] == [{"address": "127.0.0.1"}]
    assert [e.get("address") for e in domain.iter("Peer")] == ["127.0.0.1"]
    assert domain.get("id") == "any"  # whatever ros2.domain_id is
    # the environment's configuration, then ros2.dds_config, override the choice; "lan" is Cyclone's own default
    assert dds_settings(Ros2Config(), environ={"CYCLONEDDS_URI": "file:///etc/dds.xml"}).xml is None
    assert dds_network(Ros2Config(), environ={"CYCLONEDDS_URI": "file:///etc/dds.xml"}) == "CYCLONEDDS_URI"
    assert dds_settings(Ros2Config(), environ={"CYCLONEDDS_URI": " "}).network == "loopback"
    lan = dds_settings(Ros2Config(network="lan"), environ={})
    assert (lan.network, lan.xml) == ("lan", None)
    own = tmp_path / "cyclonedds.xml"
    own.write_text(
        '<CycloneDDS><Domain><General><Interfaces><NetworkInterface name="wlan0"/></Interfaces></General></Domain><!-- é --></CycloneDDS>'
    )
    mine = dds_settings(Ros2Config(network="lan", dds_config=str(own)), environ={"CYCLONEDDS_URI": "file:///etc/dds.xml"})
    assert mine.network == "dds_config" and 'name="wlan0"' in mine.xml and "&#233;" in mine.xml
    with pytest.raises(ValueError, match="'loopback' or 'lan'"):
        Ros2Config(network="wifi")


def test_a_dds_configuration_that_cannot_be_applied_stops_only_ros2(tmp_path):
    missing = Ros2Bridge(Ros2Config(enabled=True, domain_id=DOMAIN, dds_config=str(tmp_path / "nope.xml")), PrivacyConfig())
    missing.start()
    assert missing.stats().state == "failed" and "nope.xml" in missing.error and missing.stats().network == "dds_config"
    # one Cyclone DDS refuses (here DDS Security, which the bundled library is built without, or its files missing)
    secure = tmp_path / "secure.xml"
    secure.write_text(
        '<CycloneDDS><Domain id="any"><Security><Authentication><IdentityCA>file:ca.pem</IdentityCA>'
        "<IdentityCertificate>file:me.pem</IdentityCertificate><PrivateKey>file:me.key</PrivateKey></Authentication>"
        "</Security></Domain></CycloneDDS>"
    )
    refused = Ros2Bridge(Ros2Config(enabled=True, domain_id=DOMAIN, dds_config=str(secure)), PrivacyConfig())
    refused.start()
    assert refused.state == "failed" and "secure.xml" in refused.error and refused.dds.participant is None
    from cyclonedds.domain import DomainParticipant

    # a domain already open in this process keeps its own configuration: refused, not joined on it
    other = 200 + os.getpid() % 30
    held = DomainParticipant(other)
    try:
        bridge = Ros2Bridge(Ros2Config(enabled=True, domain_id=other), PrivacyConfig())
        bridge.start()
        assert bridge.state == "failed" and "already open" in bridge.error and bridge.dds.participant is None
    finally:
        del held


# -- (d) off, and a broken DDS -------------------------------------------------------------------------------------------------
def test_off_by_default_nothing_of_dds_is_imported():
    code = (
        "import sys\n"
        "from appliance.config import ApplianceConfig\n"
        "from appliance.service.api import create_app\n"
        "from appliance.service.loop import Service\n"
        "assert not ApplianceConfig().ros2.enabled\n"
        "print(any(n == 'cyclonedds' or n.startswith('cyclonedds.') or n.endswith('ros2_msgs') for n in sys.modules))\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60, check=True)
    assert out.stdout.strip() == "False"
    svc = fast_service()
    assert svc.outlets.ros2 is None and svc.stats().as_dict()["ros2_state"] == "off"


def test_a_broken_dds_library_stops_only_ros2(monkeypatch):
    monkeypatch.setitem(sys.modules, "cyclonedds.domain", None)  # an import of it raises ImportError
    svc = fast_service(fast_config(ros2={"enabled": True, "domain_id": DOMAIN}))
    svc.start()
    try:
        assert wait_for(lambda: svc.published is not None and svc.published.seq > 3, timeout=10)
        st = svc.stats().as_dict()
        assert st["ros2_state"] == "failed" and "cyclonedds" in st["ros2_error"]
    finally:
        svc.stop()
