"""The message types of ``dmpc_msgs``, dmpc's own ROS 2 interface package, as ROS 2 lays them out on DDS.

The ``.msg`` files of the shipped package (:mod:`.package`) are the interface;
these classes follow them field for field (the tests check it with ``rosbags``'
parser), and bags embed the ``.msg`` text itself.  :mod:`.convert` builds them
from dmpc's own records.
"""

from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct, types
from cyclonedds.idl import annotations as annotate

from .base import RosMessage, ros_message
from .package import msg_text
from .std import Header

__all__ = ["AgentState", "Extra", "StepRecord"]


@ros_message(definition=msg_text("Extra"))
@dataclass
@annotate.final
class Extra(IdlStruct, RosMessage, typename="dmpc_msgs::msg::dds_::Extra_"):
    """``dmpc_msgs/msg/Extra``: a named array of controller-specific values (row-major, with its shape)."""

    name: str = ""
    values: types.sequence[types.float64] = field(default_factory=list)
    shape: types.sequence[types.uint32] = field(default_factory=list)


@ros_message(definition=msg_text("AgentState"))
@dataclass
@annotate.final
class AgentState(IdlStruct, RosMessage, typename="dmpc_msgs::msg::dds_::AgentState_"):
    """``dmpc_msgs/msg/AgentState``: one agent's broadcast at one step (``msg/AgentState.msg`` documents each field)."""

    header: Header = field(default_factory=Header)
    run_id: str = ""
    agent: types.int32 = 0
    step: types.uint32 = 0
    seq: types.uint64 = 0
    kind: str = ""
    state: types.sequence[types.float64] = field(default_factory=list)
    output: types.sequence[types.float64] = field(default_factory=list)
    horizon: types.uint32 = 0
    plan: types.sequence[types.float64] = field(default_factory=list)
    output_plan: types.sequence[types.float64] = field(default_factory=list)
    extras: types.sequence[Extra] = field(default_factory=list)


@ros_message(definition=msg_text("StepRecord"))
@dataclass
@annotate.final
class StepRecord(IdlStruct, RosMessage, typename="dmpc_msgs::msg::dds_::StepRecord_"):
    """``dmpc_msgs/msg/StepRecord``: what an agent records after one step (``msg/StepRecord.msg`` documents it)."""

    header: Header = field(default_factory=Header)
    run_id: str = ""
    agent: types.int32 = 0
    step: types.uint32 = 0
    seq: types.uint64 = 0
    x: types.sequence[types.float64] = field(default_factory=list)
    y: types.sequence[types.float64] = field(default_factory=list)
    u: types.sequence[types.float64] = field(default_factory=list)
    du: types.sequence[types.float64] = field(default_factory=list)
    status: str = ""
    solve_time: types.float64 = 0.0
    iterations: types.uint32 = 0
    fallback: bool = False
    alive: bool = True
    extras: types.sequence[Extra] = field(default_factory=list)
    odom_refused: types.uint32 = 0
    watchdog: bool = False
    odom_age: types.float64 = float("nan")
