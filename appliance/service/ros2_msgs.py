"""The ROS 2 messages the appliance sends and reads, as Cyclone DDS IDL types with ROS 2's names.

ROS 2 (rosidl, rmw_cyclonedds) names the DDS type of ``pkg/msg/Type`` ``pkg::msg::dds_::Type_`` and
encodes it in plain CDR (XCDR1, little-endian): these dataclasses declare the standard definitions
field by field in their order, so ``serialize()`` gives the bytes a ROS 2 node sends. The tracks are the
project's own ``appliance_msgs/msg/PersonTrackArray``, whose ``.msg`` files ship in
``ros2/appliance_msgs`` (a package a ROS 2 workspace builds); ``people_msgs`` is the ROS 2 branch of
wg-perception/people (its ``People`` and ``Person`` ship in ``ros2/people_msgs`` for distributions without
the package) and ``vision_msgs`` its 4.x layout (ROS 2 Humble, Jazzy: ``Detection3D`` with ``id``, no
``source_cloud``; ``ObjectHypothesisWithPose`` with a nested ``ObjectHypothesis``). Importing this module imports
``cyclonedds``: only ``service.ros2`` does, lazily, when ``[ros2]`` is on.
"""

from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int32, sequence, uint8, uint32


# -- builtin_interfaces, std_msgs ---------------------------------------------------------------------------------
@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


# -- geometry_msgs ----------------------------------------------------------------------------------------------------
@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class QuaternionStamped(IdlStruct, typename="geometry_msgs::msg::dds_::QuaternionStamped_"):
    header: Header = field(default_factory=Header)
    quaternion: Quaternion = field(default_factory=Quaternion)


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


# -- nav_msgs, sensor_msgs --------------------------------------------------------------------------------------------
@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@dataclass
class Imu(IdlStruct, typename="sensor_msgs::msg::dds_::Imu_"):
    header: Header = field(default_factory=Header)
    orientation: Quaternion = field(default_factory=Quaternion)
    orientation_covariance: array[float64, 9] = field(default_factory=lambda: [0.0] * 9)
    angular_velocity: Vector3 = field(default_factory=Vector3)
    angular_velocity_covariance: array[float64, 9] = field(default_factory=lambda: [0.0] * 9)
    linear_acceleration: Vector3 = field(default_factory=Vector3)
    linear_acceleration_covariance: array[float64, 9] = field(default_factory=lambda: [0.0] * 9)


@dataclass
class CompressedImage(IdlStruct, typename="sensor_msgs::msg::dds_::CompressedImage_"):
    header: Header = field(default_factory=Header)
    format: str = ""
    data: sequence[uint8] = field(default_factory=bytes)


# -- tf2_msgs, people_msgs (ros2/people_msgs/msg/*.msg), vision_msgs 4.x -------------------------------------------------
@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: sequence[TransformStamped] = field(default_factory=list)


@dataclass
class Person(IdlStruct, typename="people_msgs::msg::dds_::Person_"):
    name: str = ""
    position: Point = field(default_factory=Point)
    velocity: Point = field(default_factory=Point)
    reliability: float64 = 0.0
    tagnames: sequence[str] = field(default_factory=list)
    tags: sequence[str] = field(default_factory=list)


@dataclass
class People(IdlStruct, typename="people_msgs::msg::dds_::People_"):
    header: Header = field(default_factory=Header)
    people: sequence[Person] = field(default_factory=list)


@dataclass
class ObjectHypothesis(IdlStruct, typename="vision_msgs::msg::dds_::ObjectHypothesis_"):
    class_id: str = ""
    score: float64 = 0.0


@dataclass
class ObjectHypothesisWithPose(IdlStruct, typename="vision_msgs::msg::dds_::ObjectHypothesisWithPose_"):
    hypothesis: ObjectHypothesis = field(default_factory=ObjectHypothesis)
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)


@dataclass
class BoundingBox3D(IdlStruct, typename="vision_msgs::msg::dds_::BoundingBox3D_"):
    center: Pose = field(default_factory=Pose)
    size: Vector3 = field(default_factory=Vector3)


@dataclass
class Detection3D(IdlStruct, typename="vision_msgs::msg::dds_::Detection3D_"):
    header: Header = field(default_factory=Header)
    results: sequence[ObjectHypothesisWithPose] = field(default_factory=list)
    bbox: BoundingBox3D = field(default_factory=BoundingBox3D)
    id: str = ""


@dataclass
class Detection3DArray(IdlStruct, typename="vision_msgs::msg::dds_::Detection3DArray_"):
    header: Header = field(default_factory=Header)
    detections: sequence[Detection3D] = field(default_factory=list)


# -- appliance_msgs (ros2/appliance_msgs/msg/*.msg) --------------------------------------------------------------------
@dataclass
class PersonTrack(IdlStruct, typename="appliance_msgs::msg::dds_::PersonTrack_"):
    id: uint32 = 0
    yaw_deg: float64 = 0.0
    pitch_deg: float64 = 0.0
    world_yaw_deg: float64 = 0.0
    world_pitch_deg: float64 = 0.0
    width_deg: float64 = 0.0
    height_deg: float64 = 0.0
    box: array[float64, 4] = field(default_factory=lambda: [0.0] * 4)
    confidence: float64 = 0.0
    age: uint32 = 0
    has_ground: bool = False
    x_m: float64 = 0.0
    y_m: float64 = 0.0
    world_x_m: float64 = 0.0
    world_y_m: float64 = 0.0
    ground_uncertainty_m: float64 = 0.0


@dataclass
class PersonTrackArray(IdlStruct, typename="appliance_msgs::msg::dds_::PersonTrackArray_"):
    header: Header = field(default_factory=Header)
    seq: uint32 = 0
    image_width: uint32 = 0
    image_height: uint32 = 0
    tracks: sequence[PersonTrack] = field(default_factory=list)


#: ROS 2's name of each type (``pkg/msg/Type``), as rosbags and ``ros2 topic`` write it
ROS_NAMES: dict[type, str] = {
    cls: cls.__idl_typename__.replace("::dds_::", "/").replace("::", "/").removesuffix("_")
    for cls in (
        Time,
        Header,
        Point,
        Vector3,
        Quaternion,
        QuaternionStamped,
        Transform,
        TransformStamped,
        Pose,
        PoseWithCovariance,
        Twist,
        TwistWithCovariance,
        Odometry,
        Imu,
        CompressedImage,
        TFMessage,
        Person,
        People,
        ObjectHypothesis,
        ObjectHypothesisWithPose,
        BoundingBox3D,
        Detection3D,
        Detection3DArray,
        PersonTrack,
        PersonTrackArray,
    )
}
