"""``nav_msgs/msg/Odometry`` as ROS 2 lays it out on DDS: what a mobile base publishes on ``odom``."""

from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct
from cyclonedds.idl import annotations as annotate

from .base import RosMessage, ros_message
from .geometry import PoseWithCovariance, TwistWithCovariance
from .std import Header

__all__ = ["Odometry"]


@ros_message
@dataclass
@annotate.final
class Odometry(IdlStruct, RosMessage, typename="nav_msgs::msg::dds_::Odometry_"):
    """``nav_msgs/msg/Odometry``: the pose in ``header.frame_id``, the twist in ``child_frame_id`` (REP 105)."""

    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)
