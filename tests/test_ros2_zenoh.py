"""The Zenoh routes at the byte level: plain Zenoh sessions play rmw_zenoh's and zenoh-bridge-ros2dds' side.

The robot side never uses dmpc's code: keys are written out by hand from
rmw_zenoh's format, payloads come from rosbags' serialiser, attachments from
zenoh-ext's own serialiser (``zenoh.ext.z_serialize``, the library rmw_zenoh's
``AttachmentData`` uses through zenoh-cpp), the Twist type hash is the one ROS 2
Jazzy publishes.  Ports are picked free on loopback; waits are bounded polls on
a condition.
"""

from __future__ import annotations

import json
import math
import threading
import time

import pytest

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("cyclonedds")
pytest.importorskip("rosbags")

import zenoh.ext as zext  # noqa: E402
from ros2_reference import reference_typestore, same  # noqa: E402

from dmpc.errors import ParameterError  # noqa: E402
from dmpc.ros2 import msgs  # noqa: E402
from dmpc.ros2.wire import COMMANDS, SENSOR, QoS, WireError  # noqa: E402
from dmpc.ros2.zenoh_format import Attachment, AttachmentError, bridge_key, qos_token, rmw_zenoh_key  # noqa: E402
from dmpc.ros2.zenoh_wire import ZenohWire  # noqa: E402
from dmpc.transports.zenoh import free_port_block, session_config  # noqa: E402

pytestmark = pytest.mark.runtime

STORE = reference_typestore()
TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"  # ROS 2 Jazzy's
ODOM_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
TIMEOUT = 30.0


def _until(condition, timeout=TIMEOUT):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


@pytest.fixture
def robot():
    """A plain Zenoh session listening on a free loopback port (the robot's router or bridge)."""
    port = free_port_block(1)
    session = zenoh.open(session_config(f"127.0.0.1:{port}", []))
    yield session, f"127.0.0.1:{port}"
    session.close()


def _ros_twist(v, omega):
    V, T = STORE.types["geometry_msgs/msg/Vector3"], STORE.types["geometry_msgs/msg/Twist"]
    return bytes(STORE.serialize_cdr(T(V(v, 0.0, 0.0), V(0.0, 0.0, omega)), "geometry_msgs/msg/Twist"))


def _ros_odometry(x):
    tree = {"header": {"stamp": {"sec": 12, "nanosec": 345}, "frame_id": "odom"}, "child_frame_id": "base_link",
            "pose": {"pose": {"position": {"x": x, "y": 2.0, "z": 0.0},
                              "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(0.3), "w": math.cos(0.3)}},
                     "covariance": [float(i) for i in range(36)]},
            "twist": {"twist": {"linear": {"x": 0.1, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.2}},
                      "covariance": [0.0] * 36}}  # fmt: skip
    from ros2_reference import theirs

    return tree, bytes(STORE.serialize_cdr(theirs(STORE, "nav_msgs/msg/Odometry", tree), "nav_msgs/msg/Odometry"))


def _rmw_attachment(seq, stamp=None, gid=bytes(range(16))):
    """rmw_zenoh's attachment as zenoh-ext serialises (int64, int64, std::array<uint8_t, 16>)."""
    stamp = time.time_ns() if stamp is None else stamp
    return zext.z_serialize((zext.Int64(seq), zext.Int64(stamp), bytes(gid))).to_bytes()


# ------------------------------------------------------------------ rmw_zenoh: what dmpc sends
def test_publisher_writes_rmw_zenoh_s_key_payload_and_attachment(robot):
    session, endpoint = robot
    got, done = [], threading.Event()

    def on_sample(sample):
        got.append((str(sample.key_expr), sample.payload.to_bytes(), sample.attachment))
        if len(got) == 20:
            done.set()

    key = f"17/minilab1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}"
    subscriber = session.declare_subscriber(key, on_sample)
    with ZenohWire([endpoint], domain=17) as wire:
        publisher = wire.publisher("/minilab1/cmd_vel", msgs.Twist, COMMANDS)
        assert _until(publisher.matched)
        before = time.time_ns()
        for k in range(20):
            publisher.publish(msgs.twist(0.01 * k, -0.5))
        after = time.time_ns()
        assert done.wait(TIMEOUT)
    subscriber.undeclare()
    assert {k for k, _, _ in got} == {key}
    assert [p for _, p, _ in got] == [_ros_twist(0.01 * k, -0.5) for k in range(20)]
    attachments = [zext.z_deserialize(tuple[zext.Int64, zext.Int64, bytes], a) for _, _, a in got]
    assert all(len(a.to_bytes()) == 33 for _, _, a in got)
    assert [seq for seq, _, _ in attachments] == list(range(1, 21))
    stamps = [stamp for _, stamp, _ in attachments]
    assert before <= stamps[0] and stamps == sorted(stamps) and stamps[-1] <= after
    gids = {gid for _, _, gid in attachments}
    assert len(gids) == 1 and len(gids.pop()) == 16


def _parse_token(key):
    parts = key.split("/")
    assert parts[0] == "@ros2_lv" and all(parts)
    out = {"domain": int(parts[1]), "zid": parts[2], "nid": parts[3], "id": parts[4], "entity": parts[5],
           "enclave": parts[6].replace("%", "/"), "namespace": parts[7].replace("%", "/"), "node": parts[8]}  # fmt: skip
    if parts[5] != "NN":
        assert len(parts) == 13
        out.update(topic=parts[9].replace("%", "/"), type=parts[10], hash=parts[11], qos=parts[12])
    else:
        assert len(parts) == 9
    return out


def _parse_qos(text):
    """rmw_zenoh's keyexpr_to_qos: six ':' parts, history/deadline/lifespan pairs, liveliness triple; empty = default."""
    reliability, durability, history, deadline, lifespan, liveliness = text.split(":")
    hist_kind, depth = history.split(",")
    assert len(deadline.split(",")) == 2 and len(lifespan.split(",")) == 2 and len(liveliness.split(",")) == 3
    return {"reliability": int(reliability or 1), "durability": int(durability or 2), "history": int(hist_kind or 1),
            "depth": int(depth or 42), "rest": (deadline, lifespan, liveliness)}  # fmt: skip


def test_liveliness_tokens_make_the_node_and_its_topics_visible(robot):
    session, endpoint = robot
    tokens, lock = {}, threading.Lock()

    def on_token(sample):
        with lock:
            tokens[str(sample.key_expr)] = str(sample.kind)

    listener = session.liveliness().declare_subscriber("@ros2_lv/5/**", on_token, history=True)
    wire = ZenohWire([endpoint], domain=5, node_name="dmpc_agent1", node_namespace="/fleet")
    wire.publisher("/minilab1/cmd_vel", msgs.Twist, COMMANDS)
    wire.subscribe("/minilab1/odom", msgs.Odometry, lambda m, t: None, SENSOR)
    assert _until(lambda: len(tokens) == 3)
    parsed = {p["entity"]: p for p in map(_parse_token, tokens)}
    assert set(parsed) == {"NN", "MP", "MS"}
    for p in parsed.values():
        assert (p["domain"], p["zid"], p["node"], p["namespace"], p["enclave"]) == (
            5,
            wire.zid,
            "dmpc_agent1",
            "/fleet",
            "/",
        )
    pub, sub = parsed["MP"], parsed["MS"]
    assert (pub["topic"], pub["type"], pub["hash"]) == (
        "/minilab1/cmd_vel",
        "geometry_msgs::msg::dds_::Twist_",
        TWIST_HASH,
    )
    assert (sub["topic"], sub["type"], sub["hash"]) == ("/minilab1/odom", "nav_msgs::msg::dds_::Odometry_", ODOM_HASH)
    assert _parse_qos(pub["qos"])["reliability"] == 1 and _parse_qos(sub["qos"])["reliability"] == 2
    assert _parse_qos(pub["qos"])["depth"] == 10 and _parse_qos(pub["qos"])["rest"] == (",", ",", ",,")
    assert pub["nid"] == sub["nid"] == parsed["NN"]["nid"] == parsed["NN"]["id"] and pub["id"] != sub["id"]
    wire.close()
    assert _until(lambda: set(tokens.values()) == {"SampleKind.DELETE"})  # closing withdraws them
    listener.undeclare()


# ------------------------------------------------------------------ rmw_zenoh: what dmpc receives
def _subscribed(wire, topic, msgtype):
    got, event = [], threading.Event()

    def callback(message, received):
        got.append((message, received))
        event.set()

    wire.subscribe(topic, msgtype, callback, SENSOR)
    return got, event


def _put_until_heard(session, key, payload, got, attachment=None):
    """Publish from the robot side until the wire has heard one (the route needs a moment after the declare)."""
    publisher = session.declare_publisher(key)
    assert _until(lambda: publisher.matching_status.matching)
    publisher.put(payload, attachment=attachment)
    assert _until(lambda: len(got) >= 1)
    return publisher


def test_subscription_decodes_what_a_ros_node_publishes(robot):
    session, endpoint = robot
    tree, payload = _ros_odometry(1.5)
    key = f"3/minilab3/odom/nav_msgs::msg::dds_::Odometry_/{ODOM_HASH}"
    with ZenohWire([endpoint], domain=3) as wire:
        got, _ = _subscribed(wire, "/minilab3/odom", msgs.Odometry)
        before = time.time()
        publisher = _put_until_heard(session, key, payload, got, attachment=_rmw_attachment(1))
        for seq in range(2, 6):
            publisher.put(payload, attachment=_rmw_attachment(seq))
        assert _until(lambda: len(got) == 5)
        assert wire.stats() == {"received": 5, "refused": dict.fromkeys(wire.stats()["refused"], 0)}
    message, received = got[0]
    assert isinstance(message, msgs.Odometry) and same(message, tree)
    assert before <= received <= time.time()
    assert msgs.odometry_pose(message).theta == pytest.approx(0.6)


def test_other_hashes_types_and_attachments_are_refused_and_counted(robot):
    session, endpoint = robot
    good_key = f"0/minilab1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}"
    payload = _ros_twist(0.2, 0.1)
    with ZenohWire([endpoint], domain=0) as wire:
        got, _ = _subscribed(wire, "/minilab1/cmd_vel", msgs.Twist)
        warmup = _put_until_heard(session, good_key, payload, got, attachment=_rmw_attachment(1))
        bad = [
            ("0/minilab1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_" + "0" * 64, _rmw_attachment(1), payload),
            (f"0/minilab1/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/{TWIST_HASH}", _rmw_attachment(1), payload),
            (good_key, None, payload),  # no attachment: a ROS subscriber drops it
            (good_key, _rmw_attachment(2)[:20], payload),  # another length
            (good_key, _rmw_attachment(2)[:16] + b"\x0f" + bytes(16), payload),  # another layout
            (good_key, _rmw_attachment(0), payload),  # sequence numbers start at 1
            (good_key, _rmw_attachment(3), b"\x00\x01\x00\x00\x01"),  # not a Twist
        ]
        for key, attachment, data in bad:
            session.put(key, data, attachment=attachment)
        warmup.put(payload, attachment=_rmw_attachment(4))
        expected = {"attachment": 4, "type": 1, "type_hash": 1, "undecodable": 1, "callback": 0}
        assert _until(lambda: wire.stats()["refused"] == expected and len(got) == 2), wire.stats()
        assert wire.stats()["received"] == 2 and all(same(m, msgs.twist(0.2, 0.1)) for m, _ in got)
        # another domain is another graph: not even seen
        session.put(good_key.replace("0/", "1/", 1), payload, attachment=_rmw_attachment(5))
        warmup.put(payload, attachment=_rmw_attachment(6))
        assert _until(lambda: len(got) == 3) and wire.stats()["refused"] == expected


def test_a_callback_that_raises_is_counted_and_delivery_goes_on(robot):
    session, endpoint = robot
    key = f"0/r/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}"
    calls = []

    def callback(message, received):
        calls.append(message)
        if len(calls) == 1:
            raise RuntimeError("a bug in the callback")

    with ZenohWire([endpoint]) as wire:
        wire.subscribe("/r/cmd_vel", msgs.Twist, callback, COMMANDS)
        publisher = _put_until_heard(session, key, _ros_twist(0.0, 0.0), calls, attachment=_rmw_attachment(1))
        publisher.put(_ros_twist(1.0, 0.0), attachment=_rmw_attachment(2))
        assert _until(lambda: len(calls) == 2)
        assert _until(lambda: wire.stats()["refused"]["callback"] == 1 and wire.stats()["received"] == 1)


# ------------------------------------------------------------------ zenoh-bridge-ros2dds
@pytest.mark.parametrize(("namespace", "prefix"), [("/", ""), ("/robotA", "robotA/")])
def test_bridge_route_is_the_topic_name_and_bare_cdr(robot, namespace, prefix):
    session, endpoint = robot
    heard, done = [], threading.Event()

    def on_sample(sample):
        heard.append((str(sample.key_expr), sample.payload.to_bytes(), sample.attachment))
        done.set()

    subscriber = session.declare_subscriber(f"{prefix}minilab1/cmd_vel", on_sample)
    tree, odom = _ros_odometry(-0.5)
    with ZenohWire([endpoint], route="bridge", bridge_namespace=namespace) as wire:
        publisher = wire.publisher("/minilab1/cmd_vel", msgs.Twist, COMMANDS)
        assert _until(publisher.matched)
        publisher.publish(msgs.twist(0.3, 0.4))
        assert done.wait(TIMEOUT)
        got, _ = _subscribed(wire, "/minilab1/odom", msgs.Odometry)
        _put_until_heard(session, f"{prefix}minilab1/odom", odom, got)  # the bridge attaches nothing
        assert wire.describe()["route"] == "bridge"
    subscriber.undeclare()
    assert heard == [(f"{prefix}minilab1/cmd_vel", _ros_twist(0.3, 0.4), None)]
    assert same(got[0][0], tree)


# ------------------------------------------------------------------ formats and refusals
def test_attachment_layout_is_zenoh_ext_s():
    reference = _rmw_attachment(7, 1_766_000_000_123_456_789, bytes(range(100, 116)))
    mine = Attachment(7, 1_766_000_000_123_456_789, bytes(range(100, 116)))
    assert mine.to_bytes() == reference and len(reference) == 33
    assert Attachment.from_bytes(reference) == mine
    for bad, why in [(None, "no attachment"), (reference[:32], "33 bytes"), (reference + b"\x00", "33 bytes"),
                     (reference[:16] + b"\x11" + reference[17:], "0x10 at offset 16"),
                     (_rmw_attachment(-3), "start at 1")]:  # fmt: skip
        with pytest.raises(AttachmentError, match=why):
            Attachment.from_bytes(bad)


def test_keys_and_qos_tokens():
    assert rmw_zenoh_key(0, "/minilab1/cmd_vel", "geometry_msgs::msg::dds_::Twist_", TWIST_HASH) == (
        f"0/minilab1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}")  # fmt: skip
    assert bridge_key("/minilab1/odom") == "minilab1/odom" and bridge_key("/odom", "/lab/r1") == "lab/r1/odom"
    assert qos_token(QoS()) == "::,10:,:,:,,"
    assert qos_token(QoS(reliable=False, depth=42)) == "2::,:,:,:,,"
    assert qos_token(QoS(transient_local=True, depth=1)) == ":1:,1:,:,:,,"
    for bad in (-1, 233, 1.0, True):
        with pytest.raises(ParameterError, match=r"domain id must be an integer in \[0, 232\]"):
            rmw_zenoh_key(bad, "/a", "t", "h")


def test_the_wire_refuses_what_it_cannot_honour(robot):
    _, endpoint = robot
    with pytest.raises(ParameterError, match="route must be one of"):
        ZenohWire([endpoint], route="dds")
    with pytest.raises(ParameterError, match="sequence of 'host:port'"):
        ZenohWire(endpoint)
    with pytest.raises(ParameterError, match="domain id"):
        ZenohWire([endpoint], domain=300)
    with ZenohWire([endpoint]) as wire:
        with pytest.raises(ParameterError, match="transient-local"):
            wire.publisher("/a", msgs.Twist, QoS(transient_local=True))
        with pytest.raises(ParameterError, match="not a message class"):
            wire.subscribe("/a", dict, lambda m, t: None, COMMANDS)
        with pytest.raises(ParameterError, match="token"):
            wire.publisher("/a//b", msgs.Twist, COMMANDS)
        publisher = wire.publisher("/a", msgs.Twist, COMMANDS)
        with pytest.raises(ParameterError, match="publishes Twist, got Odometry"):
            publisher.publish(msgs.Odometry())
        description = wire.describe()
        assert json.loads(json.dumps(description)) == description and description["domain"] == 0
    wire.close()  # idempotent
    with pytest.raises(WireError, match="closed"):
        publisher.publish(msgs.twist(0, 0))
    with pytest.raises(WireError, match="closed"):
        wire.publisher("/b", msgs.Twist, COMMANDS)
