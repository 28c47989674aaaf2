"""rosbag2 files: dmpc's bags read by rosbags and by mcap + mcap-ros2-support, and ROS's bags read by dmpc.

The bags ``ros2 bag record`` makes are stood in for by rosbags' own writer (its
type store's definitions and serialiser, MCAP and SQLite 3 storage), and a
Humble-style bag without definitions by removing them from the SQLite file.
"""

from __future__ import annotations

import math
import sqlite3
import threading
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("rosbags")
pytest.importorskip("mcap_ros2")

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from ros2_reference import reference_typestore, same, theirs
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from ruamel.yaml import YAML

from dmpc.errors import ParameterError
from dmpc.messages import StateMessage
from dmpc.ros2 import msgs
from dmpc.ros2.bag import BagError, BagWriter, bag_topics, read_bag
from dmpc.ros2.wire import COMMANDS, SENSOR

STORE = reference_typestore()
T0 = 1_766_000_000 * 10**9


def _run_messages(seed=3, steps=40):
    """What a 2-robot run records: odometry, commands, poses, agent states and step records (odd strings too)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(steps):
        t = T0 + k * 100_000_000
        for i, ns in enumerate(("minilab1", "minilab22")):
            x, y, th = rng.normal(size=3)
            odom = msgs.odometry(x, y, th, t - 3_000_000, v=rng.normal(), omega=rng.normal(), frame_id="odom",
                                 child_frame_id=f"{ns}/base_link")  # fmt: skip
            odom.pose.covariance = rng.normal(size=36).tolist()
            out.append((f"/{ns}/odom", msgs.Odometry, odom, t))
            out.append((f"/{ns}/cmd_vel", msgs.Twist, msgs.twist(*rng.normal(size=2)), t + 2_000_000))
            out.append((f"/{ns}/pose2d", msgs.Pose2D, msgs.pose2d(x, y, th), t))
            plan = rng.normal(size=(5, 3))
            message = StateMessage.from_arrays(
                i,
                k,
                [x, y, th],
                plan,
                k * 0.1,
                output=[x, y],
                output_plan=plan[:, :2],
                kind="unicycle-nmpc",
                extras={"age": [0.01 * k], "e" * (k % 4): [1.0]},
            )
            out.append(
                (
                    f"/{ns}/dmpc/state",
                    msgs.AgentState,
                    msgs.to_agent_state(message, run_id="run-" + "x" * (k % 5), seq=k + 1, frame_id="world"),
                    t,
                )
            )
            row = {
                "k": k,
                "x": [x, y, th],
                "y": [x, y],
                "u": rng.normal(size=2).tolist(),
                "du": [0.0, 0.1],
                "status": "solved" if k % 7 else "max_iter",
                "solve_time": 1e-3,
                "iterations": k,
                "fallback": k % 7 == 0,
                "alive": True,
                "extras": {"step_time": 0.002, "m": [[1.0, 2.0]]},
                "odom_refused": k // 10,
                "watchdog": k == 3,
                "odom_age": math.nan if k == 0 else 0.03,
            }
            out.append(
                (
                    f"/{ns}/dmpc/record",
                    msgs.StepRecord,
                    msgs.step_record(row, run_id="run", agent=i, seq=k + 1, stamp_ns=t),
                    t + 5_000_000,
                )
            )
    out.append(("/minilab1/cmd_vel_stamped", msgs.TwistStamped, msgs.twist_stamped(0.1, 0.2, T0, "base_link"), T0))
    return out


def _write(path, messages, **kwargs):
    with BagWriter(path, **kwargs) as bag:
        bag.add_topic("/minilab1/odom", msgs.Odometry, SENSOR)
        bag.add_topic("/minilab1/cmd_vel", msgs.Twist, COMMANDS)
        for topic, _, message, t in messages:
            bag.write(topic, message, t)
    return path


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    messages = _run_messages()
    return _write(tmp_path_factory.mktemp("bags") / "run", messages), messages


def _by_topic(messages):
    out = {}
    for topic, cls, message, t in messages:
        out.setdefault(topic, []).append((cls, message, t))
    return out


def _fields_tree(cls, obj):
    """Values of ``obj`` (any reader's object with attribute access) read by the field names of dmpc's class."""
    tree = {}
    for f in cls.ros_fields():
        value = getattr(obj, f.name)
        if f.nested:
            sub = msgs.message_class(f.type)
            value = [_fields_tree(sub, v) for v in value] if f.container else _fields_tree(sub, value)
        elif f.container:
            value = list(np.asarray(value).tolist()) if f.type != "string" else list(value)
        tree[f.name] = value
    return tree


def test_rosbags_reads_every_message_from_the_embedded_definitions(bag):
    path, messages = bag
    expected = _by_topic(messages)
    seen = {}
    with AnyReader([path]) as reader:  # no default type store: only what the bag embeds
        for connection, t, raw in reader.messages():
            cls, original, t_written = expected[connection.topic][seen.setdefault(connection.topic, 0)]
            seen[connection.topic] += 1
            assert connection.msgtype == cls.ros_type_name() and t == t_written
            assert bytes(raw) == original.serialize()
            assert same(reader.deserialize(raw, connection.msgtype), original)
    assert seen == {topic: len(v) for topic, v in expected.items()}


def test_mcap_ros2_decodes_every_message_independently(bag):
    path, messages = bag
    expected = _by_topic(messages)
    seen = {}
    (storage,) = path.glob("*.mcap")
    with storage.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            cls, original, t_written = expected[channel.topic][seen.setdefault(channel.topic, 0)]
            seen[channel.topic] += 1
            assert (schema.name, schema.encoding, channel.message_encoding) == (cls.ros_type_name(), "ros2msg", "cdr")
            assert "offered_qos_profiles" in channel.metadata
            assert message.log_time == t_written and message.data == original.serialize()
            assert same(_fields_tree(cls, decoded), original)
    assert seen == {topic: len(v) for topic, v in expected.items()}


def test_metadata_has_type_hashes_and_offered_qos(bag):
    path, messages = bag
    doc = YAML(typ="safe").load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert doc["version"] == 9 and doc["storage_identifier"] == "mcap" and doc["message_count"] == len(messages)
    topics = {t["topic_metadata"]["name"]: t for t in doc["topics_with_message_count"]}
    expected = _by_topic(messages)
    assert set(topics) == set(expected)
    for name, entry in topics.items():
        meta = entry["topic_metadata"]
        assert meta["type_description_hash"] == STORE.hash_rihs01(meta["type"])  # rosbags' own hash
        assert meta["serialization_format"] == "cdr" and entry["message_count"] == len(expected[name])
        (qos,) = meta["offered_qos_profiles"]
        assert qos["reliability"] == ("best_effort" if name == "/minilab1/odom" else "reliable")
        assert (qos["durability"], qos["history"], qos["depth"]) == ("volatile", "keep_last", 10)
    assert doc["starting_time"]["nanoseconds_since_epoch"] == min(t for *_, t in messages)


def test_read_bag_gives_dmpc_s_classes_in_time_order(bag):
    path, messages = bag
    got = list(read_bag(path))
    assert len(got) == len(messages)
    assert [m.t_ns for m in got] == sorted(m.t_ns for m in got)
    expected = _by_topic(messages)
    seen = {}
    for topic, ros_type, t, message in got:
        cls, original, t_written = expected[topic][seen.setdefault(topic, 0)]
        seen[topic] += 1
        assert type(message) is cls and ros_type == cls.ros_type_name() and t == t_written
        assert message.serialize() == original.serialize()
    states = [m.message for m in got if m.topic == "/minilab22/dmpc/state"]
    assert msgs.from_agent_state(states[7]).plan_array.shape == (5, 3)
    only = list(read_bag(path, topics=["/minilab1/odom"]))
    assert {m.topic for m in only} == {"/minilab1/odom"} and len(only) == len(expected["/minilab1/odom"])
    info = bag_topics(path)
    assert info["/minilab1/cmd_vel"] == ("geometry_msgs/msg/Twist", 40, msgs.type_hash("geometry_msgs/msg/Twist"))


def test_cdr_bytes_are_written_as_given(tmp_path):
    twist = msgs.twist(0.3, -0.4)
    raw = twist.serialize()
    with BagWriter(tmp_path / "b") as bag:
        bag.write("/r/cmd_vel", raw, T0, msgtype=msgs.Twist)
        bag.write("/r/cmd_vel", bytearray(raw), T0 + 1)
    (storage,) = (tmp_path / "b").glob("*.mcap")
    with storage.open("rb") as f:
        assert [m.data for _, _, m in make_reader(f).iter_messages()] == [raw, raw]


# ------------------------------------------------------------------ bags from ROS (rosbags' writer stands in)
def _reference_messages():
    V, T = STORE.types["geometry_msgs/msg/Vector3"], STORE.types["geometry_msgs/msg/Twist"]
    odom = theirs(STORE, "nav_msgs/msg/Odometry", _odom_tree())
    imu = STORE.types["sensor_msgs/msg/Imu"]
    imu_msg = imu(header=odom.header, orientation=odom.pose.pose.orientation,
                  orientation_covariance=np.zeros(9), angular_velocity=V(0.0, 0.0, 1.0),
                  angular_velocity_covariance=np.zeros(9), linear_acceleration=V(0.0, 0.0, 9.8),
                  linear_acceleration_covariance=np.zeros(9))  # fmt: skip
    return [("/minilab1/odom", "nav_msgs/msg/Odometry", odom), ("/minilab1/cmd_vel", "geometry_msgs/msg/Twist",
            T(V(0.2, 0.0, 0.0), V(0.0, 0.0, -0.5))), ("/imu", "sensor_msgs/msg/Imu", imu_msg)]  # fmt: skip


def _odom_tree():
    return {"header": {"stamp": {"sec": 1_766_000_000, "nanosec": 5}, "frame_id": "odom"},
            "child_frame_id": "base_footprint",
            "pose": {"pose": {"position": {"x": 1.0, "y": -2.0, "z": 0.0},
                              "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(0.4), "w": math.cos(0.4)}},
                     "covariance": [0.01 * i for i in range(36)]},
            "twist": {"twist": {"linear": {"x": 0.2, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.1}},
                      "covariance": [0.0] * 36}}  # fmt: skip


def _ros_bag(path, storage):
    with Writer(path, version=9, storage_plugin=storage) as writer:
        for k, (topic, ros_type, message) in enumerate(_reference_messages()):
            connection = writer.add_connection(topic, ros_type, typestore=STORE)
            writer.write(connection, T0 + k, STORE.serialize_cdr(message, ros_type))
    return path


@pytest.mark.parametrize("storage", [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
def test_read_bag_reads_a_bag_ros_recorded(tmp_path, storage):
    path = _ros_bag(tmp_path / "ros", storage)
    got = {m.topic: m for m in read_bag(path)}
    odom = got["/minilab1/odom"]
    assert isinstance(odom.message, msgs.Odometry) and odom.t_ns == T0
    assert same(odom.message, _odom_tree())
    pose = msgs.odometry_pose(odom.message)
    assert pose.theta == pytest.approx(0.8) and pose.child_frame_id == "base_footprint"
    assert (
        isinstance(got["/minilab1/cmd_vel"].message, msgs.Twist) and got["/minilab1/cmd_vel"].message.angular.z == -0.5
    )
    imu = got["/imu"]  # no class of dmpc: rosbags' object
    assert imu.ros_type == "sensor_msgs/msg/Imu" and imu.message.linear_acceleration.z == 9.8


def test_read_bag_reads_a_humble_bag_without_definitions(tmp_path):
    path = _ros_bag(tmp_path / "humble", StoragePlugin.SQLITE3)
    (db,) = path.glob("*.db3")
    with sqlite3.connect(db) as con:
        con.execute("DELETE FROM message_definitions")
    got = {m.topic: m.message for m in read_bag(path)}
    assert same(got["/minilab1/odom"], _odom_tree()) and isinstance(got["/minilab1/odom"], msgs.Odometry)


def test_a_type_the_bag_defines_otherwise_is_not_taken_for_dmpc_s(tmp_path):
    """An AgentState of another layout (another RIHS01 hash) decodes with the bag's definition, not dmpc's class."""
    store = get_typestore(Stores.ROS2_JAZZY)
    old = "std_msgs/Header header\nint32 agent\nfloat64[] state\n"
    store.register(get_types_from_msg(old, "dmpc_msgs/msg/AgentState"))
    cls = store.types["dmpc_msgs/msg/AgentState"]
    message = cls(header=store.types["std_msgs/msg/Header"](store.types["builtin_interfaces/msg/Time"](1, 2), "w"),
                  agent=3, state=np.array([1.0, 2.0]))  # fmt: skip
    with Writer(tmp_path / "old", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection("/a/dmpc/state", "dmpc_msgs/msg/AgentState", typestore=store)
        writer.write(connection, T0, store.serialize_cdr(message, "dmpc_msgs/msg/AgentState"))
    (got,) = list(read_bag(tmp_path / "old"))
    assert not isinstance(got.message, msgs.AgentState)
    assert got.message.agent == 3 and got.message.state.tolist() == [1.0, 2.0]


# ------------------------------------------------------------------ safety of the files
def test_an_existing_bag_is_kept_unless_overwrite(tmp_path):
    first = _write(tmp_path / "b", _run_messages(steps=2))
    with pytest.raises(BagError, match=r"holds a bag already .*overwrite=True"):
        BagWriter(first)
    assert len(list(read_bag(first))) == len(_run_messages(steps=2))
    _write(first, _run_messages(steps=3), overwrite=True)
    assert len(list(read_bag(first))) == len(_run_messages(steps=3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]  # no temporary folder left
    (tmp_path / "file").write_text("x")
    with pytest.raises(BagError, match="is a file, not a folder"):
        BagWriter(tmp_path / "file", overwrite=True)


def test_a_bag_goes_into_a_run_folder_beside_the_record(tmp_path):
    """DIR holds the bag (metadata.yaml + storage) and DIR/record; writing or replacing the bag keeps the rest."""
    run = tmp_path / "run"
    (run / "record").mkdir(parents=True)
    (run / "record" / "meta.json").write_text("{}")
    _write(run, _run_messages(steps=2))
    assert sorted(p.name for p in run.iterdir()) == ["metadata.yaml", "record", "run.mcap"]
    assert len(list(read_bag(run))) == len(_run_messages(steps=2))
    with AnyReader([run]) as reader:
        assert reader.message_count == len(_run_messages(steps=2))
    with pytest.raises(BagError, match="holds a bag already"):
        BagWriter(run)
    # a bag of ros2 bag record's naming there before is replaced whole
    (run / "run_0.mcap").write_bytes(b"old")
    meta = (run / "metadata.yaml").read_text().replace("- run.mcap", "- run_0.mcap")
    (run / "metadata.yaml").write_text(meta)
    _write(run, _run_messages(steps=3), overwrite=True)
    assert sorted(p.name for p in run.iterdir()) == ["metadata.yaml", "record", "run.mcap"]
    assert (run / "record" / "meta.json").read_text() == "{}"
    assert len(list(read_bag(run))) == len(_run_messages(steps=3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_an_interrupted_recording_leaves_nothing_at_the_target(tmp_path):
    with pytest.raises(RuntimeError, match="stop"):
        with BagWriter(tmp_path / "b") as bag:
            bag.write("/r/cmd_vel", msgs.twist(0.1, 0.0), T0)
            raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []
    old = _write(tmp_path / "keep", _run_messages(steps=1))
    with pytest.raises(RuntimeError, match="stop"):
        with BagWriter(old, overwrite=True) as bag:
            bag.write("/r/cmd_vel", msgs.twist(0.1, 0.0), T0)
            raise RuntimeError("stop")
    assert len(list(read_bag(old))) == len(_run_messages(steps=1))  # the old bag is untouched


def test_a_target_that_appears_meanwhile_is_not_overwritten_and_the_bag_is_kept(tmp_path):
    bag = BagWriter(tmp_path / "b")
    bag.write("/r/cmd_vel", msgs.twist(0.1, 0.0), T0)
    _write(tmp_path / "b", _run_messages(steps=1))  # another writer finished first
    with pytest.raises(BagError, match="finished bag is kept at") as info:
        bag.close()
    kept = Path(str(info.value).rsplit("kept at ", 1)[1])
    assert [m.message for m in read_bag(kept)] == [msgs.twist(0.1, 0.0)]


def test_writing_refuses_what_is_not_a_message_of_the_topic(tmp_path):
    with BagWriter(tmp_path / "b") as bag:
        bag.add_topic("/r/cmd_vel", msgs.Twist)
        with pytest.raises(ParameterError, match="records geometry_msgs/msg/Twist, not nav_msgs/msg/Odometry"):
            bag.write("/r/cmd_vel", msgs.Odometry(), T0)
        with pytest.raises(ParameterError, match="is not a CDR message"):
            bag.write("/r/cmd_vel", b"\x07\x07\x07\x07", T0)
        with pytest.raises(ParameterError, match="give msgtype="):
            bag.write("/r/other", msgs.twist(0, 0).serialize(), T0)
        with pytest.raises(ParameterError, match=r"\[0, 2\*\*63\)"):
            bag.write("/r/cmd_vel", msgs.twist(0, 0), -1)
        with pytest.raises(ParameterError, match="token"):
            bag.write("/r/cmd-vel", msgs.twist(0, 0), T0)
        with pytest.raises(ParameterError, match="not a message class"):
            bag.add_topic("/r/x", dict)
        bag.write("/r/cmd_vel", msgs.twist(0, 0), T0)
    with pytest.raises(BagError, match="closed"):
        bag.write("/r/cmd_vel", msgs.twist(0, 0), T0)
    assert bag.close() == tmp_path / "b" and bag.message_count == 1


def test_threads_write_concurrently(tmp_path):
    with BagWriter(tmp_path / "b") as bag:

        def publish(i):
            for k in range(200):
                bag.write(f"/r{i}/cmd_vel", msgs.twist(i, k), T0 + k)

        threads = [threading.Thread(target=publish, args=(i,)) for i in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    got = list(read_bag(tmp_path / "b"))
    assert len(got) == 800
    for i in range(4):
        assert [m.message.angular.z for m in got if m.topic == f"/r{i}/cmd_vel"] == list(range(200))


def test_what_is_not_a_bag_or_is_torn_is_refused_clearly(tmp_path):
    with pytest.raises(BagError, match="not a rosbag2 folder"):
        list(read_bag(tmp_path / "missing"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match=r"no metadata\.yaml"):
        list(read_bag(tmp_path / "empty"))
    path = _write(tmp_path / "b", _run_messages(steps=5))
    (storage,) = path.glob("*.mcap")
    with pytest.raises(BagError, match="give the folder"):
        list(read_bag(storage))
    data = storage.read_bytes()
    storage.write_bytes(data[: len(data) // 2])  # killed while writing
    with pytest.raises(BagError, match=r"torn|truncated"):
        list(read_bag(path))
    storage.write_bytes(b"not an mcap file at all")
    with pytest.raises(BagError, match=r"torn|truncated"):
        list(read_bag(path))
    (path / "metadata.yaml").write_text("::: not yaml [")
    with pytest.raises(BagError, match="cannot be read"):
        list(read_bag(path))
