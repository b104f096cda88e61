"""ROS 2 over DDS: the messages' CDR against rosbags' own, a subscriber in another process, a heading over DDS.

Everything runs in a DDS domain of this test run's own, the service on its default configuration (the loopback
interface only: CYCLONEDDS_URI is cleared for this module) and the subscribers in other processes with the same
loopback configuration in their CYCLONEDDS_URI. What is not tested here: a ROS 2 node itself (rclpy,
rmw_cyclonedds): there is no ROS installation.
"""

from __future__ import annotations

import dataclasses
import json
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
from appliance.service.ros2 import LOOPBACK_CONFIG, Ros2Bridge, dds_network, dds_settings, dds_topic, from_stamp, to_stamp

ROOT = Path(__file__).resolve().parents[1]
MSG_DIR = ROOT / "ros2" / "appliance_msgs" / "msg"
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
    """rosbags' definitions of the standard ROS 2 messages, and the project's from its .msg files."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name in ("PersonTrack", "PersonTrackArray"):
        types.update(get_types_from_msg((MSG_DIR / f"{name}.msg").read_text(encoding="utf-8"), f"appliance_msgs/msg/{name}"))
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
    assert dds_topic("/appliance", "tracks") == "rt/appliance/tracks"
    assert dds_topic("/robot1/appliance", "image/compressed") == "rt/robot1/appliance/image/compressed"
    assert dds_topic("/odom", "") == "rt/odom"
    with pytest.raises(Exception, match="ROS 2 name"):
        Ros2Config(namespace="/bad name")
    assert Ros2Config(heading_topic="odom").heading_topic == "/odom"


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


def offline_bridge(cfg: Ros2Config, privacy: PrivacyConfig | None = None) -> Ros2Bridge:
    bridge = Ros2Bridge(cfg, privacy or PrivacyConfig())
    bridge._msgs = m
    bridge._writers = {k: FakeWriter() for k in ("tracks", "image/compressed", "camera_orientation")}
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
    sent = bridge._writers["tracks"].sent
    assert [s.seq for s in sent] == [1, 2, 3, 4, 5, 6]
    first = sent[0]
    assert first.header.frame_id == "cam" and from_stamp(first.header.stamp.sec, first.header.stamp.nanosec) == pytest.approx(t0, abs=1e-6)
    assert (first.image_width, first.image_height) == (640, 320)
    a, b = first.tracks
    assert (a.id, a.yaw_deg, a.pitch_deg, a.world_yaw_deg, a.box) == (4, -20.0, 5.0, 70.0, [10.0, 20.0, 30.0, 90.0])
    assert a.has_ground and (a.x_m, a.y_m, a.world_x_m, a.world_y_m, a.ground_uncertainty_m) == (2.0, -1.0, 2.5, -0.5, 0.2)
    assert not b.has_ground and b.x_m == 0.0
    images = bridge._writers["image/compressed"].sent
    assert len(images) == 2 and images[0].format == "jpeg"
    assert cv2.imdecode(np.frombuffer(images[0].data, np.uint8), cv2.IMREAD_COLOR).shape == (320, 640, 3)
    (q,) = {
        tuple(round(v, 9) for v in (o.quaternion.x, o.quaternion.y, o.quaternion.z, o.quaternion.w))
        for o in bridge._writers["camera_orientation"].sent
    }
    assert np.allclose(q, quat_z(-90.0), atol=1e-8)  # the camera turned right 90: REP-103 yaw -90
    assert bridge._writers["camera_orientation"].sent[0].header.frame_id == "appliance_world"


def test_the_published_picture_is_the_privacy_masked_one():
    privacy = PrivacyConfig(sectors=[PrivacySector(yaw_deg=(-180.0, 0.0), frame="camera")], color=(0, 0, 255))
    bridge = offline_bridge(Ros2Config(enabled=True, image_hz=5.0, image_quality=95), privacy)
    image = np.full((320, 640, 3), 200, np.uint8)
    bridge.offer(1, 1797000000.0, (640, 320), [], np.eye(3), 0.0, image, now=1.0)
    bridge._send(bridge._queue.popleft())
    (msg,) = bridge._writers["image/compressed"].sent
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
    bridge._msgs = m
    now = time.time()
    bridge._take_heading(m.Imu(m.Header(m.Time(*to_stamp(now - 0.1))), m.Quaternion(*quat_z(30.0))), now)
    assert heading.latest.yaw_deg == pytest.approx(-30.0) and heading.latest.timestamp == pytest.approx(now - 0.1, abs=1e-6)
    assert heading.position() is None  # an IMU says nothing of where the robot is
    bridge._take_heading(m.Imu(m.Header(), m.Quaternion(*quat_z(-10.0))), now)  # a zero stamp: now
    assert heading.latest.timestamp == now and heading.latest.yaw_deg == pytest.approx(10.0)

    class Reader:
        def take(self, N):
            return [
                m.Imu(m.Header(m.Time(*to_stamp(now + 60.0))), m.Quaternion(*quat_z(5.0))),  # a wrong clock
                m.Imu(m.Header(), m.Quaternion(0.0, 0.0, 0.0, 0.0)),  # not a rotation
            ]

    bridge._on_heading(Reader())
    assert bridge.headings_refused == 2 and bridge.headings_received == 2 and "heading refused" in bridge.error


def test_a_heading_over_ros2_that_jumps_is_refused_and_counted_as_post_ego_does():
    heading = ExternalHeading(max_age_s=0.5, max_rate_deg_s=720.0)
    bridge = Ros2Bridge(Ros2Config(enabled=True, heading_topic="/odom"), PrivacyConfig(), heading)
    bridge._msgs = m
    now = time.time()

    def odom(t, yaw_left_deg):
        pose = m.Pose(m.Point(1.0, 2.0, 0.0), m.Quaternion(*quat_z(yaw_left_deg)))
        return m.Odometry(m.Header(m.Time(*to_stamp(t)), "odom"), "base_link", m.PoseWithCovariance(pose))

    class Reader:
        def __init__(self, msgs):
            self.msgs = msgs

        def take(self, N):
            return self.msgs

    # 10 deg in 50 ms (200 deg/s), then 170 deg in 10 ms: the second refused; then 20 deg in 0.1 s from the first
    bridge._on_heading(Reader([odom(now - 0.3, 0.0), odom(now - 0.25, 10.0), odom(now - 0.24, 180.0), odom(now - 0.15, 30.0)]))
    assert bridge.headings_received == 3 and bridge.headings_refused == 1 and heading.refused_jumps == 1
    assert "max_rate_deg_s" in bridge.error and heading.latest.yaw_deg == pytest.approx(-30.0)
    # a robot re-localised after more than ego.external_max_age_s: its new heading is taken as it is
    bridge._on_heading(Reader([odom(now + 0.5, -150.0)]))
    assert heading.latest.yaw_deg == pytest.approx(150.0) and heading.refused_jumps == 1 and bridge.headings_received == 4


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
    assert refused.state == "failed" and "secure.xml" in refused.error and refused._participant is None
    from cyclonedds.domain import DomainParticipant

    # a domain already open in this process keeps its own configuration: refused, not joined on it
    other = 200 + os.getpid() % 30
    held = DomainParticipant(other)
    try:
        bridge = Ros2Bridge(Ros2Config(enabled=True, domain_id=other), PrivacyConfig())
        bridge.start()
        assert bridge.state == "failed" and "already open" in bridge.error and bridge._participant is None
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
