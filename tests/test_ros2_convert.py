"""ROS 2 names, time, poses and dmpc's records as dmpc_msgs: against ROS 2's rules, scipy and rosbags."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("rosbags")

from hypothesis import given, settings
from hypothesis import strategies as st
from ros2_reference import reference_typestore, same
from scipy.spatial.transform import Rotation

import dmpc
from dmpc import graphs, models
from dmpc.errors import DimensionError, ParameterError
from dmpc.messages import LEADER, StateMessage
from dmpc.ros2 import msgs

STORE = reference_typestore()


# ------------------------------------------------------------------ names
@pytest.mark.parametrize(
    ("ros", "dds"),
    [
        ("/minilab1/cmd_vel", "rt/minilab1/cmd_vel"),
        ("/odom", "rt/odom"),
        ("minilab3/odom", "rt/minilab3/odom"),
        ("/_hidden/a_1", "rt/_hidden/a_1"),
    ],
)
def test_dds_topic_is_rt_plus_the_name_without_its_slash(ros, dds):
    assert msgs.dds_topic_name(ros) == dds
    assert msgs.ros_topic_from_dds(dds) == ("/" + ros.lstrip("/"))


@pytest.mark.parametrize(("name", "why"), [
    ("", "must name a topic"), ("/", "must name a topic"), ("/a//b", "empty token"), ("/a/b/", "empty token"),
    ("/1robot/odom", "starts with a digit"), ("/a-b", "character other than"), ("/a b", "character other than"),
    ("~/odom", "private names"), ("/{node}/odom", "substitutions"), ("/é", "character other than"),
    ("/" + "a" * 247, "at most 247"),
])  # fmt: skip
def test_bad_ros_names_are_refused_clearly(name, why):
    with pytest.raises(ParameterError, match=why):
        msgs.dds_topic_name(name)


def test_longest_name_is_accepted_and_non_strings_refused():
    assert msgs.validate_topic_name("/" + "a" * 246) == "/" + "a" * 246
    with pytest.raises(ParameterError, match="must be a string"):
        msgs.validate_topic_name(None)
    with pytest.raises(ParameterError, match="no 'rt/' prefix"):
        msgs.ros_topic_from_dds("rq/minilab1/srvRequest")


def test_topic_name_joins_a_namespace_as_ros_resolves_it():
    assert msgs.topic_name("minilab1", "cmd_vel") == "/minilab1/cmd_vel"
    assert msgs.topic_name("/minilab1/", "dmpc/state") == "/minilab1/dmpc/state"
    assert msgs.topic_name("", "odom") == msgs.topic_name("/", "odom") == "/odom"
    assert msgs.topic_name("minilab1", "/tf") == "/tf"
    with pytest.raises(ParameterError, match="starts with a digit"):
        msgs.topic_name("3robot", "odom")


def test_type_names():
    assert msgs.dds_type_name("nav_msgs/msg/Odometry") == "nav_msgs::msg::dds_::Odometry_"
    assert msgs.dds_type_name("nav_msgs/Odometry") == "nav_msgs::msg::dds_::Odometry_"
    assert msgs.ros_type_from_dds("dmpc_msgs::msg::dds_::AgentState_") == "dmpc_msgs/msg/AgentState"
    with pytest.raises(ParameterError, match="not the DDS name"):
        msgs.ros_type_from_dds("geometry_msgs::msg::Twist")


# ------------------------------------------------------------------ time
def test_time_follows_ros2_s_example():
    """builtin_interfaces/Time.msg: -1.7 s is sec -2, nanosec 3e8; 1.7 s is sec 1, nanosec 7e8."""
    assert msgs.time_from_seconds(-1.7) == msgs.Time(sec=-2, nanosec=300_000_000)
    assert msgs.time_from_seconds(1.7) == msgs.Time(sec=1, nanosec=700_000_000)
    assert msgs.time_to_seconds(msgs.Time(sec=-2, nanosec=300_000_000)) == pytest.approx(-1.7, abs=1e-12)


@given(st.integers(-(2**31) * 10**9, (2**31 - 1) * 10**9 + 999_999_999))
def test_nanoseconds_round_trip_through_time(ns):
    stamp = msgs.time_from_ns(ns)
    assert 0 <= stamp.nanosec < 10**9 and -(2**31) <= stamp.sec < 2**31
    assert msgs.time_to_ns(stamp) == ns
    assert msgs.Time.deserialize(stamp.serialize()) == stamp


def test_malformed_and_unrepresentable_times_are_refused():
    with pytest.raises(ParameterError, match="below 1e9"):
        msgs.time_to_ns(msgs.Time(sec=0, nanosec=10**9))
    with pytest.raises(ParameterError, match="int32"):
        msgs.time_from_ns(2**31 * 10**9)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ParameterError, match="finite"):
            msgs.time_from_seconds(bad)
    with pytest.raises(ParameterError, match="integer"):
        msgs.time_from_ns(1.5)


def test_now_is_the_wall_clock():
    import time

    before = time.time_ns()
    stamp = msgs.time_to_ns(msgs.now())
    assert before <= stamp <= time.time_ns()


# ------------------------------------------------------------------ poses and velocities
@given(st.floats(-50, 50))
def test_yaw_round_trips_and_matches_scipy(theta):
    q = msgs.quaternion_from_yaw(theta)
    assert math.isclose(math.hypot(q.x, q.y, q.z, q.w), 1.0, rel_tol=1e-12)
    yaw = msgs.yaw_from_quaternion(q)
    assert -math.pi <= yaw <= math.pi
    assert (math.cos(yaw), math.sin(yaw)) == pytest.approx((math.cos(theta), math.sin(theta)), abs=1e-12)
    reference = Rotation.from_euler("z", theta).as_quat()  # (x, y, z, w), up to the sign of a unit quaternion
    sign = 1.0 if reference[3] * q.w + reference[2] * q.z >= 0 else -1.0
    assert sign * reference == pytest.approx([q.x, q.y, q.z, q.w], abs=1e-12)


@settings(max_examples=200)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: sum(v * v for v in q) > 1e-6),
       st.floats(0.1, 10))  # fmt: skip
def test_yaw_of_any_quaternion_is_scipy_s_zyx_yaw(q, scale):
    x, y, z, w = (scale * v for v in q)
    rotation = Rotation.from_quat([x, y, z, w])
    if abs(rotation.as_matrix()[2, 0]) > 1 - 1e-6:  # pitch +-90 degrees: yaw and roll are one angle
        return
    expected = rotation.as_euler("ZYX")[0]
    got = msgs.yaw_from_quaternion(msgs.Quaternion(x=x, y=y, z=z, w=w))
    assert math.isclose(math.cos(got), math.cos(expected), abs_tol=1e-7)
    assert math.isclose(math.sin(got), math.sin(expected), abs_tol=1e-7)


def test_bad_orientations_are_refused():
    with pytest.raises(ParameterError, match="zero quaternion"):
        msgs.yaw_from_quaternion(msgs.Quaternion(0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ParameterError, match=r"quaternion\.z must be finite"):
        msgs.yaw_from_quaternion(msgs.Quaternion(0.0, 0.0, math.nan, 1.0))


def test_odometry_to_pose_with_frames_and_stamp():
    odom = msgs.odometry(1.5, -2.0, 0.75, 1_700_000_000_123_456_789, v=0.3, omega=-0.2, frame_id="odom",
                         child_frame_id="minilab1/base_link")  # fmt: skip
    wire = msgs.Odometry.deserialize(odom.serialize())
    pose = msgs.odometry_pose(wire)
    assert (pose.x, pose.y, pose.v, pose.omega) == (1.5, -2.0, 0.3, -0.2)
    assert pose.theta == pytest.approx(0.75, abs=1e-12)
    assert pose.stamp_ns == 1_700_000_000_123_456_789 and pose.stamp == pytest.approx(1_700_000_000.1234568)
    assert (pose.frame_id, pose.child_frame_id) == ("odom", "minilab1/base_link")
    reference = STORE.deserialize_cdr(odom.serialize(), "nav_msgs/msg/Odometry")
    assert reference.header.stamp.sec == 1_700_000_000 and reference.header.stamp.nanosec == 123_456_789
    assert reference.pose.pose.orientation.z == pytest.approx(math.sin(0.375))


def test_non_finite_odometry_is_refused():
    odom = msgs.odometry(0.0, 0.0, 0.0, 0)
    odom.pose.pose.position.y = math.inf
    with pytest.raises(ParameterError, match=r"position\.y must be finite"):
        msgs.odometry_pose(odom)
    odom = msgs.odometry(0.0, 0.0, 0.0, 0)
    odom.header.stamp.nanosec = 2 * 10**9
    with pytest.raises(ParameterError, match="below 1e9"):
        msgs.odometry_pose(odom)


def test_twist_from_v_omega_is_what_a_base_reads():
    cmd = msgs.twist(0.4, -1.25)
    reference = STORE.deserialize_cdr(cmd.serialize(), "geometry_msgs/msg/Twist")
    assert (reference.linear.x, reference.linear.y, reference.linear.z) == (0.4, 0.0, 0.0)
    assert (reference.angular.x, reference.angular.y, reference.angular.z) == (0.0, 0.0, -1.25)
    stamped = msgs.twist_stamped(0.4, -1.25, 5 * 10**9 + 7, "base_link")
    reference = STORE.deserialize_cdr(stamped.serialize(), "geometry_msgs/msg/TwistStamped")
    assert (reference.header.stamp.sec, reference.header.stamp.nanosec) == (5, 7)
    assert reference.twist.linear.x == 0.4
    for bad in ((math.nan, 0.0), (0.0, math.inf)):
        with pytest.raises(ParameterError, match="must be finite"):
            msgs.twist(*bad)
    assert msgs.pose2d(1.0, 2.0, 3.0) == msgs.Pose2D(1.0, 2.0, 3.0)


# ------------------------------------------------------------------ StateMessage <-> AgentState
FLOATS = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def state_messages(draw):
    n, p = draw(st.integers(1, 4)), draw(st.integers(1, 3))
    horizon = draw(st.integers(0, 4))
    plan = draw(st.lists(st.lists(FLOATS, min_size=n, max_size=n), min_size=horizon, max_size=horizon))
    with_output = draw(st.booleans())
    out_plan = draw(st.lists(st.lists(FLOATS, min_size=p, max_size=p), min_size=horizon, max_size=horizon))
    extras = draw(st.dictionaries(st.text(max_size=6), st.lists(FLOATS, max_size=3).map(tuple), max_size=3))
    return StateMessage(
        agent=draw(st.integers(LEADER, 50)), step=draw(st.integers(0, 2**32 - 1)),
        state=tuple(draw(st.lists(FLOATS, min_size=n, max_size=n))),
        plan=tuple(map(tuple, plan)) or None, time=draw(st.integers(0, 2**40)) / 10**6,
        output=tuple(draw(st.lists(FLOATS, min_size=p, max_size=p))) if with_output else None,
        output_plan=tuple(map(tuple, out_plan)) if with_output and horizon else None,
        kind=draw(st.sampled_from(["linear-mpc", "unicycle-nmpc", "fixed-time", "leader", ""])), extras=extras,
    )  # fmt: skip


@settings(max_examples=150, deadline=None)
@given(state_messages(), st.integers(1, 2**64 - 1), st.text(max_size=12))
def test_state_message_survives_agent_state_exactly(message, seq, run_id):
    wire = msgs.to_agent_state(message, run_id=run_id, seq=seq, frame_id="world").serialize()
    back = msgs.AgentState.deserialize(wire)
    assert (back.run_id, back.seq, back.header.frame_id) == (run_id, seq, "world")
    assert msgs.from_agent_state(back) == message
    # and rosbags (the .msg file) reads the same numbers at the agreed places
    ref = STORE.deserialize_cdr(wire, "dmpc_msgs/msg/AgentState")
    assert ref.agent == message.agent and ref.step == message.step and ref.kind == message.kind
    assert ref.state.tolist() == list(message.state)
    rows = 0 if message.plan is None else len(message.plan)
    assert ref.horizon == rows
    if message.plan is not None:
        assert ref.plan.reshape(rows, -1).tolist() == [list(r) for r in message.plan]
    assert [e.name for e in ref.extras] == list(message.extras)


def test_agent_message_of_a_real_agent_round_trips():
    mpc = dmpc.CondensedMPC(models.double_integrator(T=0.1), Hp=5, Hu=2, u_bounds=(-1, 1))
    agent = dmpc.Agent(0, mpc, x0=[2.0, 0.0], exchange="plan")
    inbox = dmpc.Inbox(step=0, time=0.0, neighbors={})
    agent.commit(agent.decide(inbox), np.array([1.9, -0.1]))
    message = agent.message(step=1, time=0.1)
    assert message.plan is not None
    state = msgs.to_agent_state(message, run_id="r", seq=1, stamp_ns=123)
    assert state.header.stamp == msgs.Time(sec=0, nanosec=123) and state.horizon == 5
    back = msgs.from_agent_state(msgs.AgentState.deserialize(state.serialize()))
    np.testing.assert_array_equal(back.plan_array, message.plan_array)
    assert back.time == 123e-9


def test_bad_agent_states_are_refused():
    good = msgs.to_agent_state(StateMessage(0, 1, (1.0, 2.0), ((1.0, 2.0), (3.0, 4.0))), run_id="r", seq=1)
    for change, error, why in [
        (dict(plan=[1.0, 2.0, 3.0]), DimensionError, "not a multiple of horizon = 2"),
        (dict(horizon=0), DimensionError, "not a multiple of horizon = 0"),
        (dict(horizon=3, plan=[]), DimensionError, "plan and output_plan are empty"),
        (dict(agent=-2), ParameterError, "must be >= -1"),
        (dict(extras=[msgs.Extra("a", [1.0]), msgs.Extra("a", [2.0])]), ParameterError, "names 'a' twice"),
        (dict(extras=[msgs.Extra("a", [1.0, 2.0], [3])]), DimensionError, "2 values but shape"),
        (dict(header=msgs.Header(stamp=msgs.Time(0, 10**9))), ParameterError, "below 1e9"),
    ]:  # fmt: skip
        bad = msgs.AgentState(**{**good.__dict__, **change})
        with pytest.raises(error, match=why):
            msgs.from_agent_state(bad)
    for kwargs, why in [(dict(seq=0), "start at 1"), (dict(seq=2**64), "uint64 range"), (dict(seq=1.0), "integer")]:
        with pytest.raises(ParameterError, match=why):
            msgs.to_agent_state(StateMessage(0, 0, (1.0,)), run_id="r", **kwargs)
    with pytest.raises(DimensionError, match="plan has 2 rows but output_plan 1"):
        msgs.to_agent_state(StateMessage(0, 0, (1.0,), ((1.0,), (2.0,)), output=(1.0,), output_plan=((1.0,),)),
                            run_id="r", seq=1)  # fmt: skip


# ------------------------------------------------------------------ step records
def _real_step_row():
    """The step record the Zenoh runtime's agent 0 publishes after step 0 (dmpc.runtime.node._last_row)."""
    from dmpc.runtime.node import _last_row
    from dmpc.scheduler import Scheduler, build_team

    mpc = dmpc.CondensedMPC(models.single_integrator(T=0.1), Hp=4, Hu=2)
    team = build_team(mpc, graphs.periodic(graphs.thesis_ch3_switching()), [[50.0], [-35.0], [60.0], [-200.0]])
    sched = Scheduler(team, dmpc.InProcessBus())
    sched.step(0)
    return team, _last_row(sched, 0, 0.002, math.nan)


def test_step_record_carries_the_runtime_s_row_and_the_recorder_takes_it_back():
    pytest.importorskip("zenoh")
    from dmpc.runtime.recorder import RecordBuilder

    team, row = _real_step_row()
    row = {**row, "odom_refused": 3, "watchdog": True, "odom_age": 0.04}
    msg = msgs.step_record(row, run_id="run-7", agent=0, seq=1, stamp_ns=10**8, frame_id="world")
    wire = msg.serialize()
    ref = STORE.deserialize_cdr(wire, "dmpc_msgs/msg/StepRecord")
    assert ref.x.tolist() == row["x"] and ref.u.tolist() == row["u"] and ref.status == row["status"]
    assert (ref.odom_refused, ref.watchdog, ref.odom_age) == (3, True, 0.04)
    assert {e.name: e.values.tolist() for e in ref.extras}["step_time"] == [0.002]
    back = msgs.step_row(msgs.StepRecord.deserialize(wire))
    assert same({k: v for k, v in back.items()}, {k: v for k, v in row.items() if k != "g"})
    builder = RecordBuilder(team, steps=5)
    assert builder.add(0, json.dumps(back), 0.0) is None  # the Zenoh recorder accepts it as its own


def test_step_record_keeps_the_shape_of_every_extra():
    row = {
        "k": 2,
        "x": [1.0],
        "y": [1.0],
        "u": [0.5],
        "du": [0.1],
        "status": "solved",
        "extras": {"scalar": 0.5, "vector1": [0.25], "matrix": [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], "empty": []},
    }
    back = msgs.step_row(msgs.StepRecord.deserialize(msgs.step_record(row, run_id="r", agent=1, seq=4,
                                                                      stamp_ns=0).serialize()))  # fmt: skip
    assert back["extras"] == row["extras"]
    assert math.isnan(back["odom_age"]) and back["odom_refused"] == 0 and back["watchdog"] is False


def test_bad_step_records_are_refused():
    row = {"k": 0, "x": [1.0], "y": [1.0], "u": [0.5], "du": [0.1], "status": "solved"}
    with pytest.raises(ParameterError, match=r"has no \['status'\]"):
        msgs.step_record({k: v for k, v in row.items() if k != "status"}, run_id="r", agent=0, seq=1, stamp_ns=0)
    with pytest.raises(ParameterError, match="agent >= 0"):
        msgs.step_record(row, run_id="r", agent=LEADER, seq=1, stamp_ns=0)
    with pytest.raises(ParameterError, match="iterations = -1 is out of the uint32 range"):
        msgs.step_record({**row, "iterations": -1}, run_id="r", agent=0, seq=1, stamp_ns=0)
    with pytest.raises(ParameterError, match="k = -1 is out of the uint32 range"):
        msgs.step_record({**row, "k": -1}, run_id="r", agent=0, seq=1, stamp_ns=0)
