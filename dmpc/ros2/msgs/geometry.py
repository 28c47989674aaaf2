"""``geometry_msgs`` types a mobile base speaks, as ROS 2 lays them out on DDS (covariances inline, ``double[36]``)."""

from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct, types
from cyclonedds.idl import annotations as annotate

from .base import RosMessage, ros_message
from .std import Header

__all__ = [
    "Point",
    "Pose",
    "Pose2D",
    "PoseWithCovariance",
    "Quaternion",
    "Twist",
    "TwistStamped",
    "TwistWithCovariance",
    "Vector3",
]


def _zeros36() -> list[float]:
    return [0.0] * 36


@ros_message
@dataclass
@annotate.final
class Vector3(IdlStruct, RosMessage, typename="geometry_msgs::msg::dds_::Vector3_"):
    """``geometry_msgs/msg/Vector3``."""

    x: types.float64 = 0.0
    y: types.float64 = 0.0
    z: types.float64 = 0.0


@ros_message
@dataclass
@annotate.final
class Twist(IdlStruct, RosMessage, typename="geometry_msgs::msg::dds_::Twist_"):
    """``geometry_msgs/msg/Twist``: linear (m/s) and angular (rad/s) velocity; a base reads linear.x, angular.z."""

    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@ros_message
@dataclass
@annotate.final
class TwistStamped(IdlStruct, RosMessage, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    """``geometry_msgs/msg/TwistStamped``."""

    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)


@ros_message
@dataclass
@annotate.final
class Point(IdlStruct, RosMessage, typename="geometry_msgs::msg::dds_::Point_"):
    """``geometry_msgs/msg/Point``."""

    x: types.float64 = 0.0
    y: types.float64 = 0.0
    z: types.float64 = 0.0


@ros_message
@dataclass
@annotate.final
class Quaternion(IdlStruct, RosMessage, typename="geometry_msgs::msg::dds_::Quaternion_"):
    """``geometry_msgs/msg/Quaternion`` (the identity by default, as in ROS)."""

    x: types.float64 = 0.0
    y: types.float64 = 0.0
    z: types.float64 = 0.0
    w: types.float64 = 1.0


@ros_message
@dataclass
@annotate.final
class Pose(IdlStruct, RosMessage, typename="geometry_msgs::msg::dds_::Pose_"):
    """``geometry_msgs/msg/Pose``."""

    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@ros_message
@dataclass
@annotate.final
class Pose2D(IdlStruct, RosMessage, typename="geometry_msgs::msg::dds_::Pose2D_"):
    """``geometry_msgs/msg/Pose2D``: a planar pose (m, m, rad)."""

    x: types.float64 = 0.0
    y: types.float64 = 0.0
    theta: types.float64 = 0.0


@ros_message
@dataclass
@annotate.final
class PoseWithCovariance(IdlStruct, RosMessage, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    """``geometry_msgs/msg/PoseWithCovariance``: ``covariance`` is the row-major 6x6 matrix (x, y, z, rot x, y, z)."""

    pose: Pose = field(default_factory=Pose)
    covariance: types.array[types.float64, 36] = field(default_factory=_zeros36)


@ros_message
@dataclass
@annotate.final
class TwistWithCovariance(IdlStruct, RosMessage, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    """``geometry_msgs/msg/TwistWithCovariance``: ``covariance`` is row-major 6x6."""

    twist: Twist = field(default_factory=Twist)
    covariance: types.array[types.float64, 36] = field(default_factory=_zeros36)
