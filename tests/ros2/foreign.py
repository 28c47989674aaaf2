"""A ROS 2 peer that dmpc's code never touched: its types come from rosbags, its DDS calls are cyclonedds' own.

:func:`foreign_types` builds Cyclone DDS ``IdlStruct`` classes from the field
lists of ``rosbags``' type store (ROS 2 Jazzy's definitions, plus
``dmpc_msgs`` parsed by rosbags from the shipped ``.msg`` files): nothing of
:mod:`dmpc.ros2.msgs` is used, so a mismatch between dmpc's types and ROS's
shows as a robot that never hears a command or an agent that never hears the
robot.

:class:`ForeignRobot` is a differential-drive base written against those
types and the raw cyclonedds API: it reads ``rt/<ns>/cmd_vel``, integrates the
unicycle exactly at its own rate, and writes ``rt/<ns>/odom`` (with best-effort
or reliable QoS, as real bases do both), logging every command received and
every odometry sample sent.  It can pause its odometry and send bad samples
(non-finite, stamps backwards, a wrong frame, stamps ahead of the clock).
"""

import dataclasses
import math
import threading
import time
import types as pytypes
from pathlib import Path

from cyclonedds.core import Policy, Qos
from cyclonedds.idl import IdlStruct
from cyclonedds.idl import annotations as annotate
from cyclonedds.idl import types as idl
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype

MSG_DIR = Path(__file__).resolve().parents[2] / "dmpc" / "ros2" / "dmpc_msgs" / "msg"

#: Cyclone DDS's Python spelling of ROS 2's primitive types.
_PRIMITIVES = {"float64": idl.float64, "float32": idl.float32, "int8": idl.int8, "uint8": idl.uint8,
               "int16": idl.int16, "uint16": idl.uint16, "int32": idl.int32, "uint32": idl.uint32,
               "int64": idl.int64, "uint64": idl.uint64, "byte": idl.uint8, "char": idl.uint8, "bool": bool,
               "string": str}  # fmt: skip

#: The loopback configuration, written here rather than taken from dmpc.
LOOPBACK_XML = ('<CycloneDDS xmlns="https://cdds.io/config"><Domain Id="any"><General><Interfaces>'
                '<NetworkInterface name="lo"/></Interfaces><AllowMulticast>false</AllowMulticast></General>'
                "<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>100"
                '</MaxAutoParticipantIndex><Peers><Peer address="127.0.0.1"/></Peers></Discovery></Domain>'
                "</CycloneDDS>")  # fmt: skip


def reference_store():
    """rosbags' ROS 2 Jazzy store with ``dmpc_msgs`` parsed by rosbags from the ``.msg`` files."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for path in sorted(MSG_DIR.glob("*.msg")):
        store.register(get_types_from_msg(path.read_text(), f"dmpc_msgs/msg/{path.stem}"))
    return store


def foreign_types(store=None):
    """Return ``{ros type: IdlStruct class}`` built from rosbags' field lists (every type of the store on demand)."""
    store = store or reference_store()
    built = {}

    def element(node):
        kind, spec = node
        if kind == Nodetype.BASE:
            name, bound = spec
            return idl.bounded_str[bound] if name == "string" and bound else _PRIMITIVES[name]
        if kind == Nodetype.NAME:
            return build(spec)
        raise TypeError(f"nested container {node!r}")

    def default(node):
        kind, spec = node
        if kind == Nodetype.NAME:
            cls = build(spec)
            return dataclasses.field(default_factory=cls)
        if kind == Nodetype.ARRAY:
            sub, n = spec
            return dataclasses.field(default_factory=lambda: [_zero(sub)] * n)
        if kind == Nodetype.SEQUENCE:
            return dataclasses.field(default_factory=list)
        return dataclasses.field(default=_zero(node))

    def annotation(node):
        kind, spec = node
        if kind == Nodetype.ARRAY:
            sub, n = spec
            return idl.array[element(sub), n]
        if kind == Nodetype.SEQUENCE:
            sub, n = spec
            return idl.sequence[element(sub), n] if n else idl.sequence[element(sub)]
        return element(node)

    def build(name):
        if name in built:
            return built[name]
        _consts, fields = store.fielddefs[name]
        pkg, _, short = name.split("/")
        annotations = {fname: annotation(node) for fname, node in fields}
        defaults = {fname: default(node) for fname, node in fields}

        def body(ns):
            ns["__annotations__"] = annotations
            ns.update(defaults)

        cls = pytypes.new_class(f"Foreign{short}", (IdlStruct,), {"typename": f"{pkg}::msg::dds_::{short}_"}, body)
        cls = dataclasses.dataclass(annotate.final(cls))
        built[name] = cls
        return cls

    class Types(dict):
        def __missing__(self, key):
            self[key] = build(key)
            return self[key]

    return Types()


def _zero(node):
    kind, spec = node
    if kind == Nodetype.BASE:
        return "" if spec[0] == "string" else False if spec[0] == "bool" else 0
    return None


def quaternion(yaw):
    """``(x, y, z, w)`` of a rotation by ``yaw`` about z."""
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)


def qos(reliable):
    kind = Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)) if reliable \
        else Policy.Reliability.BestEffort  # fmt: skip
    return Qos(kind, Policy.Durability.Volatile, Policy.History.KeepLast(10))


class ForeignRobot:
    """A differential-drive base on raw cyclonedds with rosbags-built types (module docstring).

    ``commands``: ``[(recv_wall_s, v, omega)]``; ``sent``: ``[(stamp_ns, x, y, theta)]`` of good samples.
    """

    def __init__(self, participant, types, namespace, pose=(0.0, 0.0, 0.0), rate=50.0, reliable_odom=False,
                 odom_frame="odom", base_frame="base_link"):  # fmt: skip
        self.types = types
        self.ns = namespace
        self.pose = list(pose)
        self.period = 1.0 / rate
        self.odom_frame, self.base_frame = odom_frame, base_frame
        Twist, Odometry = types["geometry_msgs/msg/Twist"], types["nav_msgs/msg/Odometry"]
        self.Odometry = Odometry
        self.cmd_reader = DataReader(participant, Topic(participant, f"rt/{namespace}/cmd_vel", Twist), qos=qos(True))
        self.odom_writer = DataWriter(participant, Topic(participant, f"rt/{namespace}/odom", Odometry),
                                      qos=qos(reliable_odom))  # fmt: skip
        self.commands = []
        self.sent = []
        self.cmd = (0.0, 0.0)
        self.odometry_on = threading.Event()
        self.odometry_on.set()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"foreign-{namespace}")

    def start(self):
        self._thread.start()
        return self

    def stop(self, drain: float = 0.5, longest: float = 5.0):
        """Stop the robot's loop, then keep reading commands until none came for ``drain`` s (at most ``longest``).

        A real base goes on listening after its driver stops it: a last command still in flight (a member's halt
        on a loaded machine) is logged rather than lost to the test's own timing.
        """
        self._stop.set()
        self._thread.join(timeout=2.0)
        quiet_since = start = time.monotonic()
        while time.monotonic() - quiet_since < drain and time.monotonic() - start < longest:
            before = len(self.commands)
            self._take_commands()
            if len(self.commands) > before:
                quiet_since = time.monotonic()
            time.sleep(0.02)

    def odometry(self, x, y, theta, stamp_ns, frame=None, child=None):
        """An Odometry message of this robot's (foreign) type."""
        t = self.types
        qx, qy, qz, qw = quaternion(theta)
        header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                                                 nanosec=stamp_ns % 10**9),
                                          frame_id=frame or self.odom_frame)  # fmt: skip
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        )
        msg = self.Odometry(header=header, child_frame_id=child or self.base_frame)
        msg.pose.pose = pose
        msg.twist.twist.linear.x, msg.twist.twist.angular.z = float(self.cmd[0]), float(self.cmd[1])
        return msg

    def publish(self, msg):
        self.odom_writer.write(msg)

    def _take_commands(self):
        for s in self.cmd_reader.take(64):
            if getattr(getattr(s, "sample_info", None), "valid_data", True):
                with self._lock:
                    self.commands.append((time.time(), s.linear.x, s.angular.z))
                if math.isfinite(s.linear.x) and math.isfinite(s.angular.z):
                    self.cmd = (s.linear.x, s.angular.z)

    def _run(self):
        n, t0 = 0, time.time()
        while not self._stop.is_set():
            n += 1
            delay = t0 + n * self.period - time.time()
            if delay > 0:
                self._stop.wait(delay)
            self._take_commands()
            v, w = self.cmd
            x, y, th = self.pose
            h = self.period
            if abs(w) > 1e-9:
                x += v / w * (math.sin(th + w * h) - math.sin(th))
                y -= v / w * (math.cos(th + w * h) - math.cos(th))
            else:
                x, y = x + v * h * math.cos(th), y + v * h * math.sin(th)
            self.pose = [x, y, th + w * h]
            if self.odometry_on.is_set():
                stamp = time.time_ns()
                self.publish(self.odometry(*self.pose, stamp))
                with self._lock:
                    self.sent.append((stamp, *self.pose))

    def received(self):
        with self._lock:
            return list(self.commands)
