"""``builtin_interfaces/msg/Time`` and ``std_msgs/msg/Header`` as ROS 2 lays them out on DDS.

``Time`` is ROS 2 time: ``sec`` (int32) plus ``nanosec`` (uint32, below 1e9), so
-1.7 s is ``sec=-2, nanosec=300000000``; :mod:`.clock` converts it.
"""

from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct, types
from cyclonedds.idl import annotations as annotate

from .base import RosMessage, ros_message

__all__ = ["Header", "Time"]


@ros_message
@dataclass
@annotate.final
class Time(IdlStruct, RosMessage, typename="builtin_interfaces::msg::dds_::Time_"):
    """``builtin_interfaces/msg/Time``: seconds (int32) and nanoseconds (uint32, < 1e9)."""

    sec: types.int32 = 0
    nanosec: types.uint32 = 0


@ros_message
@dataclass
@annotate.final
class Header(IdlStruct, RosMessage, typename="std_msgs::msg::dds_::Header_"):
    """``std_msgs/msg/Header``: the time of the data and the frame it is expressed in."""

    stamp: Time = field(default_factory=Time)
    frame_id: str = ""
