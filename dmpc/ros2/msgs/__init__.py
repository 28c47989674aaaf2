"""ROS 2 message types on the wire, without a ROS installation.

The types a mobile base speaks (``builtin_interfaces/Time``, ``std_msgs/Header``,
``geometry_msgs/{Vector3, Twist, TwistStamped, Point, Quaternion, Pose, Pose2D,
PoseWithCovariance, TwistWithCovariance}``, ``nav_msgs/Odometry``) and dmpc's own
interface package ``dmpc_msgs`` (``AgentState``, ``Extra``, ``StepRecord``;
shipped as a colcon-buildable package, :func:`package_path`), as Cyclone DDS
``IdlStruct`` classes laid out as ``rosidl`` lays them out for DDS: their CDR
bytes are those of a ROS 2 node.  Each class knows its ROS 2 type name, its
complete message definition and its RIHS01 hash (:class:`~.base.RosMessage`).

>>> from dmpc.ros2 import msgs
>>> cmd = msgs.twist(0.2, 0.1)                   # geometry_msgs/msg/Twist
>>> len(cmd.serialize())                          # CDR, with its 4-byte encapsulation header
52
>>> msgs.dds_topic_name("/minilab1/cmd_vel"), msgs.Twist.dds_type_name()
('rt/minilab1/cmd_vel', 'geometry_msgs::msg::dds_::Twist_')

The helpers a robot stack needs: ROS names (:mod:`.names`), ROS 2 time
(:mod:`.clock`), poses and velocities (:mod:`.kinematics`), dmpc's records as
``dmpc_msgs`` (:mod:`.convert`), type hashes (:func:`type_hash`).

Needs the ``ros2`` extra (``pip install 'dmpc[ros2]'``, for ``cyclonedds``);
names are imported on first use, so ``import dmpc.ros2.msgs`` is cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "names": ("MAX_NAME_LENGTH", "dds_topic_name", "dds_type_name", "normalize_type_name", "ros_topic_from_dds",
              "ros_type_from_dds", "topic_name", "validate_topic_name"),
    "spec": ("RosField",),
    "base": ("RosMessage", "ros_message"),
    "registry": ("message_class", "message_definition", "message_fields", "message_types", "type_hash"),
    "std": ("Header", "Time"),
    "geometry": ("Point", "Pose", "Pose2D", "PoseWithCovariance", "Quaternion", "Twist", "TwistStamped",
                 "TwistWithCovariance", "Vector3"),
    "nav": ("Odometry",),
    "dmpc_msgs": ("AgentState", "Extra", "StepRecord"),
    "package": ("msg_text", "package_path"),
    "clock": ("NS_PER_S", "now", "time_from_ns", "time_from_seconds", "time_to_ns", "time_to_seconds"),
    "kinematics": ("OdometryPose", "odometry", "odometry_pose", "pose2d", "quaternion_from_yaw", "twist",
                   "twist_stamped", "yaw_from_quaternion"),
    "convert": ("from_agent_state", "step_record", "step_row", "to_agent_state"),
}  # fmt: skip
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
