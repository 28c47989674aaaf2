"""ROS 2 message types on the wire: dmpc's CDR bytes against rosbags' serialiser, both directions.

The reference is rosbags (``tests/ros2_reference.py``): its ROS 2 Jazzy type store
for the standard types and its ``.msg`` parser for the shipped ``dmpc_msgs``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("rosbags")

from cyclonedds.idl import IdlStruct
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from ros2_reference import ours, reference_typestore, same, theirs, values

from dmpc.errors import ParameterError
from dmpc.ros2 import msgs
from dmpc.ros2.msgs.package import MESSAGES

STORE = reference_typestore()
TYPES = sorted(t for t in msgs.message_types() if not t.startswith("dmpc_test_msgs/"))  # not the tests' own
REQUIRED = {
    "builtin_interfaces/msg/Time", "std_msgs/msg/Header", "geometry_msgs/msg/Vector3", "geometry_msgs/msg/Twist",
    "geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/Point", "geometry_msgs/msg/Quaternion",
    "geometry_msgs/msg/Pose", "geometry_msgs/msg/Pose2D", "geometry_msgs/msg/PoseWithCovariance",
    "geometry_msgs/msg/TwistWithCovariance", "nav_msgs/msg/Odometry", "dmpc_msgs/msg/AgentState",
    "dmpc_msgs/msg/Extra", "dmpc_msgs/msg/StepRecord",
}  # fmt: skip


def test_every_required_type_has_a_class_with_ros2_dds_names():
    assert REQUIRED <= set(TYPES)
    for name in TYPES:
        cls = msgs.message_class(name)
        package, _, short = name.split("/")
        assert cls.ros_type_name() == name
        assert cls.__idl_typename__ == f"{package}::msg::dds_::{short}_"
        assert cls.__idl_annotations__.get("extensibility", "final") == "final"
        # XTypes type information as a ROS peer announces it: no base struct
        assert cls.__base__ is IdlStruct
        cls.__idl__.fill_type_data()


def test_twist_is_the_52_bytes_of_rosbags():
    V, T = STORE.types["geometry_msgs/msg/Vector3"], STORE.types["geometry_msgs/msg/Twist"]
    reference = bytes(STORE.serialize_cdr(T(V(0.25, -1.0, 3.5), V(0.0, 2.0, -0.125)), "geometry_msgs/msg/Twist"))
    ours_ = msgs.Twist(msgs.Vector3(0.25, -1.0, 3.5), msgs.Vector3(0.0, 2.0, -0.125)).serialize()
    assert len(reference) == 52
    assert ours_ == reference
    assert ours_[:4] == b"\x00\x01\x00\x00"  # plain CDR, little endian (XCDR1)


def test_covariance_is_an_inline_array_of_36():
    odom = msgs.Odometry()
    odom.pose.covariance = [float(i) for i in range(36)]
    data = odom.serialize()
    # CDR by hand, offsets from the end of the 4-byte encapsulation header: stamp 0..8, frame_id "" (length 1
    # and its NUL) 8..13, child_frame_id 16..21, position 24..48, orientation 48..80, covariance 80..368 with no
    # length before it, twist 368..416, its covariance 416..704.
    assert len(data) == 4 + 704
    assert np.frombuffer(data[4 + 80 : 4 + 368], dtype="<f8").tolist() == list(range(36))
    assert np.frombuffer(data[4 + 72 : 4 + 80], dtype="<f8")[0] == 1.0  # orientation.w, the identity
    with pytest.raises(Exception, match="covariance"):
        msgs.PoseWithCovariance(covariance=[0.0] * 35).serialize()


@pytest.mark.parametrize("ros_type", TYPES)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data())
def test_cdr_bytes_equal_rosbags_both_directions(ros_type, data):
    cls = msgs.message_class(ros_type)
    tree = data.draw(values(cls))
    mine, reference = ours(cls, tree), theirs(STORE, ros_type, tree)
    mine_bytes = mine.serialize()
    ref_bytes = bytes(STORE.serialize_cdr(reference, ros_type))
    assert mine_bytes == ref_bytes
    # each side reads the other's bytes back to the same values
    assert same(cls.deserialize(ref_bytes), tree)
    assert same(STORE.deserialize_cdr(mine_bytes, ros_type), tree)


@pytest.mark.parametrize("ros_type", TYPES)
def test_odd_lengths_move_the_alignment(ros_type):
    """Strings of length 0..8 before 8-byte fields: every padding case, bytes still rosbags'."""
    cls = msgs.message_class(ros_type)
    for n in range(9):
        tree = _fill(cls, "x" * n, [1.5] * n)
        assert ours(cls, tree).serialize() == bytes(STORE.serialize_cdr(theirs(STORE, ros_type, tree), ros_type))


def _fill(cls, text, seq):
    tree = {}
    for f in cls.ros_fields():
        if f.nested:
            sub = _fill(msgs.message_class(f.type), text, seq)
            tree[f.name] = [sub] * (f.length or len(seq) % 3) if f.container else sub
        elif f.type == "string":
            tree[f.name] = [text] * len(seq) if f.container else text
        elif f.container == "array":
            tree[f.name] = [1.0] * f.length
        elif f.container:
            tree[f.name] = [int(v) for v in seq] if f.type.startswith(("int", "uint")) else list(seq)
        else:
            tree[f.name] = True if f.type == "bool" else (7 if f.type.startswith(("int", "uint")) else 0.5)
    return tree


# ------------------------------------------------------------------ dmpc_msgs: the .msg files are the interface
def _rosbags_fields(ros_type):
    out = []
    for name, (kind, detail) in STORE.fielddefs[ros_type][1]:
        if kind.name in ("ARRAY", "SEQUENCE"):
            (item_kind, item), length = detail
            base = item if item_kind.name == "NAME" else item[0]
            out.append((name, base, kind.name.lower(), length))
        else:
            out.append((name, detail if kind.name == "NAME" else detail[0], "", 0))
    return out


@pytest.mark.parametrize("name", MESSAGES)
def test_dmpc_msgs_classes_follow_their_msg_files(name):
    ros_type = f"dmpc_msgs/msg/{name}"
    mine = [(f.name, f.type, f.container, f.length) for f in msgs.message_class(ros_type).ros_fields()]
    assert mine == _rosbags_fields(ros_type)


def test_agent_state_and_step_record_fields_are_the_agreed_interface():
    agreed = {
        "AgentState": "header run_id agent step seq kind state output horizon plan output_plan extras",
        "Extra": "name values shape",
        "StepRecord": "header run_id agent step seq x y u du status solve_time iterations fallback alive extras "
        "odom_refused watchdog odom_age",
    }
    for name, fields in agreed.items():
        assert [f.name for f in msgs.message_class(f"dmpc_msgs/{name}").ros_fields()] == fields.split()


def test_dmpc_msgs_constants_parse():
    consts = dict((n, v) for n, _, v in STORE.fielddefs["dmpc_msgs/msg/AgentState"][0])
    assert consts == {"LEADER": -1}


def test_package_xml_is_a_format_3_interface_package():
    root = ET.parse(msgs.package_path() / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == "dmpc_msgs"
    version = root.findtext("version")
    assert version and all(part.isdigit() for part in version.split(".")) and version.count(".") == 2
    buildtool = {e.text for e in root.findall("buildtool_depend")}
    assert {"ament_cmake", "rosidl_default_generators"} <= buildtool
    assert "rosidl_default_runtime" in {e.text for e in root.findall("exec_depend")}
    assert "std_msgs" in {e.text for e in root.findall("depend")}
    assert root.findtext("member_of_group") == "rosidl_interface_packages"
    assert root.find("export").findtext("build_type") == "ament_cmake"
    assert root.find("maintainer").get("email") and root.findtext("license")


def test_cmakelists_generates_every_shipped_message():
    text = (msgs.package_path() / "CMakeLists.txt").read_text()
    assert "project(dmpc_msgs)" in text and "rosidl_generate_interfaces(${PROJECT_NAME}" in text
    shipped = sorted(p.name for p in (msgs.package_path() / "msg").glob("*.msg"))
    assert shipped == sorted(f"{m}.msg" for m in MESSAGES)
    for name in shipped:
        assert f'"msg/{name}"' in text
    assert "DEPENDENCIES std_msgs" in text


def test_unknown_types_and_bad_classes_are_refused():
    with pytest.raises(ParameterError, match="no message class for sensor_msgs/msg/Imu"):
        msgs.message_class("sensor_msgs/msg/Imu")
    with pytest.raises(ParameterError, match="not a ROS 2 message type name"):
        msgs.type_hash("Twist")
    with pytest.raises(ParameterError, match="has no message 'Nope'"):
        msgs.msg_text("Nope")
