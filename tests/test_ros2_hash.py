"""RIHS01 type hashes (REP 2011): dmpc's own implementation against rosbags' and against published constants."""

# No ``from __future__ import annotations``: cyclonedds resolves the annotations of the test classes below
# in this module's namespace, where ``bool`` and ``str`` are not.
import json
from dataclasses import dataclass, field

import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("rosbags")

from cyclonedds.idl import (
    IdlStruct,
    types,
)
from cyclonedds.idl import annotations as annotate
from hypothesis import given, settings
from ros2_reference import ours, reference_typestore, same, theirs, values
from rosbags.typesys import get_types_from_msg

from dmpc.errors import ParameterError
from dmpc.ros2 import msgs
from dmpc.ros2.msgs import rihs

STORE = reference_typestore()

#: Hashes published by ROS 2 Jazzy itself: Twist and Odometry as ROS 2 announces them (shared/ROS2.md); Time,
#: Header, Point and Vector3 as rosidl_generator_c writes them into a Jazzy build's generated
#: ``*__description.c`` (``EXPECTED_HASH`` of the referenced types, e.g. gpd_ros' grasp_config_list__description.c).
PUBLISHED = {
    "geometry_msgs/msg/Twist": "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "nav_msgs/msg/Odometry": "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "builtin_interfaces/msg/Time": "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
    "std_msgs/msg/Header": "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
    "geometry_msgs/msg/Point": "RIHS01_6963084842a9b04494d6b2941d11444708d892da2f4b09843b9c43f42a7f6881",
    "geometry_msgs/msg/Vector3": "RIHS01_cc12fe83e4c02719f1ce8070bfd14aecd40f75a96696a67a2a1f37f7dbb0765d",
}


@pytest.mark.parametrize("ros_type", sorted(PUBLISHED))
def test_hashes_equal_the_ones_ros2_jazzy_publishes(ros_type):
    assert msgs.type_hash(ros_type) == PUBLISHED[ros_type]
    assert msgs.message_class(ros_type).ros_type_hash() == PUBLISHED[ros_type]


@pytest.mark.parametrize("ros_type", sorted(t for t in msgs.message_types() if not t.startswith("dmpc_test_msgs/")))
def test_hash_of_every_type_equals_rosbags(ros_type):
    """dmpc_msgs included: rosbags hashes the shipped .msg files as its parser reads them."""
    assert msgs.type_hash(ros_type) == STORE.hash_rihs01(ros_type)


def test_short_type_names_hash_the_same():
    assert msgs.type_hash("geometry_msgs/Twist") == msgs.type_hash("geometry_msgs/msg/Twist")


def test_a_changed_field_changes_the_hash():
    """The hash sees field names, types, order and nesting: the msg file changed in each way is another type."""
    base = "float64 x\nfloat64 y\n"
    variants = ["float64 y\nfloat64 x\n", "float64 x\nfloat32 y\n", "float64 x\nfloat64 z\n", "float64 x\n",
                "float64 x\nfloat64[] y\n", "float64 x\nfloat64[2] y\n", "float64 x\nfloat64[<=2] y\n"]  # fmt: skip
    hashes = set()
    for text in [base, *variants]:
        store = reference_typestore()
        store.register(get_types_from_msg(text, "dmpc_test/msg/Probe"))
        hashes.add(store.hash_rihs01("dmpc_test/msg/Probe"))
    assert len(hashes) == 1 + len(variants)


# A class of every kind of field dmpc can express, against the same .msg parsed by rosbags.
PROBE_MSG = """
bool a
int8 c
uint8 d
int16 e
uint16 f
int32 g
uint32 h
int64 i
uint64 j
float32 k
float64 l
string m
string<=7 n
float64[3] o
float64[] p
float64[<=4] q
string[] r
string<=5[2] s
geometry_msgs/Point[] t
geometry_msgs/Point[2] u
geometry_msgs/Point[<=3] v
std_msgs/Header w
"""


@msgs.ros_message
@dataclass
@annotate.final
class Probe(IdlStruct, msgs.RosMessage, typename="dmpc_test_msgs::msg::dds_::Probe_"):
    a: bool = False
    c: types.int8 = 0
    d: types.uint8 = 0
    e: types.int16 = 0
    f: types.uint16 = 0
    g: types.int32 = 0
    h: types.uint32 = 0
    i: types.int64 = 0
    j: types.uint64 = 0
    k: types.float32 = 0.0
    l: types.float64 = 0.0
    m: str = ""
    n: types.bounded_str[7] = ""
    o: types.array[types.float64, 3] = field(default_factory=lambda: [0.0] * 3)
    p: types.sequence[types.float64] = field(default_factory=list)
    q: types.sequence[types.float64, 4] = field(default_factory=list)
    r: types.sequence[str] = field(default_factory=list)
    s: types.array[types.bounded_str[5], 2] = field(default_factory=lambda: [""] * 2)
    t: types.sequence[msgs.Point] = field(default_factory=list)
    u: types.array[msgs.Point, 2] = field(default_factory=lambda: [msgs.Point(), msgs.Point()])
    v: types.sequence[msgs.Point, 3] = field(default_factory=list)
    w: msgs.Header = field(default_factory=msgs.Header)


@msgs.ros_message
@dataclass
@annotate.final
class Empty(IdlStruct, msgs.RosMessage, typename="dmpc_test_msgs::msg::dds_::Empty_"):
    pass


def test_every_field_kind_hashes_as_rosbags_hashes_its_msg_file():
    store = _probe_store()
    assert msgs.type_hash("dmpc_test_msgs/msg/Probe") == store.hash_rihs01("dmpc_test_msgs/msg/Probe")
    assert msgs.message_definition("dmpc_test_msgs/msg/Probe").split("\n", 1)[0] == "bool a"


@settings(max_examples=80, deadline=None)
@given(tree=values(Probe))
def test_every_field_kind_serialises_as_rosbags_serialises_it(tree):
    store = _probe_store()
    mine = ours(Probe, tree).serialize()
    assert mine == bytes(
        store.serialize_cdr(theirs(store, "dmpc_test_msgs/msg/Probe", tree), "dmpc_test_msgs/msg/Probe")
    )
    assert same(store.deserialize_cdr(mine, "dmpc_test_msgs/msg/Probe"), tree)


def _probe_store():
    store = reference_typestore()
    store.register(get_types_from_msg(PROBE_MSG, "dmpc_test_msgs/msg/Probe"))
    return store


def test_a_message_without_fields_gets_rosidl_s_placeholder_field():
    store = reference_typestore()
    store.register(get_types_from_msg("", "dmpc_test_msgs/msg/Empty"))
    assert msgs.type_hash("dmpc_test_msgs/msg/Empty") == store.hash_rihs01("dmpc_test_msgs/msg/Empty")
    description = rihs.type_description("dmpc_test_msgs/msg/Empty", msgs.message_fields)
    assert [f["name"] for f in description["type_description"]["fields"]] == ["structure_needs_at_least_one_member"]


def test_canonical_form_is_rep_2011_s():
    """The hashed text for Vector3: one line, keys in order, ', ' and ': ' separators, no default values."""
    text = json.dumps(rihs.type_description("geometry_msgs/msg/Vector3", msgs.message_fields))
    expected_start = ('{"type_description": {"type_name": "geometry_msgs/msg/Vector3", "fields": [{"name": "x", '
                      '"type": {"type_id": 11, "capacity": 0, "string_capacity": 0, "nested_type_name": ""}}')  # fmt: skip
    assert text.startswith(expected_start)
    assert text.endswith('"referenced_type_descriptions": []}')
    odom = rihs.type_description("nav_msgs/msg/Odometry", msgs.message_fields)
    names = [d["type_name"] for d in odom["referenced_type_descriptions"]]
    assert names == sorted(names) and len(names) == len(set(names)) == 9


def test_classes_that_ros_cannot_express_are_refused():
    with pytest.raises(ParameterError, match=r"no ROS 2 \.msg equivalent"):

        @msgs.ros_message
        @dataclass
        class Bad(IdlStruct, msgs.RosMessage, typename="dmpc_test_msgs::msg::dds_::Bad_"):
            c: types.byte = 0

    with pytest.raises(ParameterError, match="not the DDS name of a ROS 2 message type"):

        @msgs.ros_message
        @dataclass
        class Misnamed(IdlStruct, msgs.RosMessage, typename="Misnamed"):
            x: types.float64 = 0.0

    with pytest.raises(ParameterError, match="IdlStruct must be the first base"):

        @msgs.ros_message
        @dataclass
        class Swapped(msgs.RosMessage, IdlStruct, typename="dmpc_test_msgs::msg::dds_::Swapped_"):
            x: types.float64 = 0.0

    with pytest.raises(ParameterError, match="registered already"):

        @msgs.ros_message
        @dataclass
        class Twist(IdlStruct, msgs.RosMessage, typename="geometry_msgs::msg::dds_::Twist_"):
            x: types.float64 = 0.0
