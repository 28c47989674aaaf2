"""The ROS 2 part of a fleet file: namespaces, topics, frames, limits, domain and discovery.

:func:`dmpc.runtime.fleetfile.load_fleet` reads the whole file (one loader)
and hands the ROS 2 keys to :func:`parse_ros2`, which checks them and returns
the :class:`Ros2Settings` of ``fleet.ros2``::

    [ros2]
    domain = 7                 # DDS domain; without it ROS_DOMAIN_ID from the environment, else 0
    v_max = 0.8                # m/s: every command is clamped to |v| <= v_max (also |vx|, |vy| of a holonomic base)
    omega_max = 2.0            # rad/s: and |omega| <= omega_max
    odom_frame = "odom"        # frame_id every odometry message must carry (REP 105)
    base_frame = "base_link"   # its child_frame_id
    rate = 10.0                # Hz, the step rate (default: the file's `rate`, else 1 / T)
    watchdog = 0.5             # s: a zero Twist when the own odometry is older, or no decision came for that long
    start_timeout = 10.0       # s: a robot whose odometry never appears is an error naming its topic
    max_skew = 0.1             # s: odometry stamped further ahead of this machine's clock is refused
    [ros2.discovery]           # optional: how DDS finds the robots (CYCLONEDDS_URI wins when set)
    interface = "wlan0"        # network interface (name or address)
    peers = ["192.168.1.11"]   # unicast peers, for networks that drop multicast
    multicast = true
    # middleware = "zenoh"     # robots on rmw_zenoh or behind zenoh-bridge-ros2dds, instead of DDS:
    # [ros2.zenoh]
    # connect = ["192.168.1.10:7447"]   # the Zenoh router(s) every member connects to (rmw_zenohd, the bridge)
    # route = "rmw_zenoh"      # or "bridge"; bridge_namespace = "/robot1" for a bridge with a namespace

    [[agents]]
    namespace = "minilab1"     # its robot's topics: /minilab1/odom, /minilab1/cmd_vel, /minilab1/dmpc/state
    x0 = [-1.0, -1.0, 0.0]     # world pose at the start (where `--sim` puts its robot)
    offset = [-0.4, 0.0]
    odom_origin = [-1.0, -1.0, 0.0]   # optional: the world pose of the robot's odometry frame
    remap = { cmd_vel = "/minilab1/cmd_vel_safe", odom = "odometry/filtered" }   # optional
    twist_stamped = false      # optional: geometry_msgs/TwistStamped instead of Twist

    [leader]
    namespace = "minilab3"
    x0 = [0.0, 0.0, 0.0]       # its robot's world pose at the start (default: its reference's first pose)

A remapped name is relative to the member's namespace unless it starts with
``/``, as in ROS.  This module needs no third-party package.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import ParameterError
from .discovery import Discovery, check_domain
from .msgs.names import topic_name

__all__ = [
    "LEADER_KEYS",
    "MEMBER_KEYS",
    "MIDDLEWARES",
    "ROS2_KEYS",
    "Member",
    "Ros2Settings",
    "ZenohRoute",
    "parse_ros2",
]

#: Keys of the ``[ros2]`` table.
ROS2_KEYS = {"domain", "v_max", "omega_max", "odom_frame", "base_frame", "rate", "watchdog", "start_timeout",
             "max_skew", "discovery", "middleware", "zenoh"}  # fmt: skip
#: Middlewares a ROS 2 fleet runs on: DDS (Cyclone DDS) or Zenoh (:mod:`dmpc.ros2.zenoh_wire`).
MIDDLEWARES = ("dds", "zenoh")
#: ROS 2 keys of an ``[[agents]]`` table.
MEMBER_KEYS = {"namespace", "remap", "twist_stamped", "odom_origin"}
#: ROS 2 keys of the ``[leader]`` table.
LEADER_KEYS = {"namespace", "x0", "remap", "twist_stamped", "odom_origin"}
_REMAP = {"cmd_vel", "odom"}
_DISCOVERY = {"interface", "peers", "multicast", "max_participants"}
_ZENOH = {"connect", "listen", "route", "bridge_namespace"}


@dataclass(frozen=True)
class ZenohRoute:
    """How the members reach the robots over Zenoh (``[ros2.zenoh]``).

    Attributes
    ----------
    connect : tuple of str
        ``"host:port"`` of the Zenoh router(s) every member connects to (the robots' ``rmw_zenohd``, or a
        ``zenoh-bridge-ros2dds``).
    route : {"rmw_zenoh", "bridge"}
        The robots' side (:class:`dmpc.ros2.zenoh_wire.ZenohWire`).
    bridge_namespace : str
        The bridge's namespace (``"/"``: none).
    """

    connect: tuple[str, ...]
    route: str = "rmw_zenoh"
    bridge_namespace: str = "/"

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"connect": list(self.connect), "route": self.route, "bridge_namespace": self.bridge_namespace}


@dataclass(frozen=True)
class Member:
    """One member's robot on ROS 2: its namespace and topics, where it starts, its odometry frame.

    Attributes
    ----------
    name : str
        ``"0"``, ``"1"``, ... or ``"leader"``.
    namespace : str
        The robot's namespace (``"minilab1"``).
    odom, cmd_vel, pose2d : str
        Fully qualified topics of its odometry (``nav_msgs/Odometry``), commands and
        ``geometry_msgs/Pose2D`` (remaps applied).
    state, record : str
        dmpc's topics: ``/<namespace>/dmpc/state`` (``dmpc_msgs/AgentState``) and
        ``/<namespace>/dmpc/record`` (``dmpc_msgs/StepRecord``).
    x0 : tuple of float
        World pose ``(x, y, theta)`` at the start (m, m, rad).
    odom_origin : tuple of float, optional
        World pose of the robot's odometry frame; ``None``: its odometry poses are world poses.
    twist_stamped : bool
        Commands are ``geometry_msgs/TwistStamped`` (else ``geometry_msgs/Twist``).
    """

    name: str
    namespace: str
    odom: str
    cmd_vel: str
    pose2d: str
    state: str
    record: str
    x0: tuple[float, float, float]
    odom_origin: tuple[float, float, float] | None = None
    twist_stamped: bool = False

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"name": self.name, "namespace": self.namespace, "odom": self.odom, "cmd_vel": self.cmd_vel,
                "pose2d": self.pose2d, "state": self.state, "record": self.record, "x0": list(self.x0),
                "odom_origin": None if self.odom_origin is None else list(self.odom_origin),
                "twist_stamped": self.twist_stamped}  # fmt: skip


@dataclass(frozen=True)
class Ros2Settings:
    """The ``[ros2]`` table and the members' ROS 2 keys, checked (see the module docstring).

    Attributes
    ----------
    agents : tuple of Member
        One per agent, in the fleet's order.
    leader : Member, optional
        The leader's robot.
    domain : int, optional
        DDS domain; ``None``: ``ROS_DOMAIN_ID`` (default 0) where the member runs.
    v_max, omega_max : float
        Command limits (m/s, rad/s).
    odom_frame, base_frame : str
        Frames every odometry message must carry.
    rate : float, optional
        Steps per second (``None``: the fleet's rate, else ``1 / T``).
    watchdog : float
        Seconds of odometry age (or without a decision) after which the robot gets zero Twists.
    start_timeout : float
        Seconds a member waits for its robot's first odometry.
    max_skew : float
        Seconds an odometry stamp may be ahead of the receiver's clock.
    discovery : Discovery, optional
        DDS discovery settings (``None``: Cyclone's defaults or ``CYCLONEDDS_URI``).
    middleware : {"dds", "zenoh"}
        What the members speak: DDS (ROS 2's default) or Zenoh (``rmw_zenoh``, the bridge).
    zenoh : ZenohRoute, optional
        The Zenoh endpoints and route (with ``middleware = "zenoh"``).
    """

    agents: tuple[Member, ...]
    leader: Member | None = None
    domain: int | None = None
    v_max: float = 0.8
    omega_max: float = 2.0
    odom_frame: str = "odom"
    base_frame: str = "base_link"
    rate: float | None = None
    watchdog: float = 0.5
    start_timeout: float = 10.0
    max_skew: float = 0.1
    discovery: Discovery | None = None
    middleware: str = "dds"
    zenoh: ZenohRoute | None = None

    def members(self) -> list[Member]:
        """Every member's robot: the agents, then the leader."""
        return [*self.agents, *([self.leader] if self.leader is not None else [])]

    def describe(self) -> dict[str, Any]:
        """JSON-able description (stored in the record's metadata)."""
        return {"domain": self.domain, "v_max": self.v_max, "omega_max": self.omega_max,
                "odom_frame": self.odom_frame, "base_frame": self.base_frame, "rate": self.rate,
                "watchdog": self.watchdog, "start_timeout": self.start_timeout, "max_skew": self.max_skew,
                "discovery": None if self.discovery is None else self.discovery.describe(),
                "middleware": self.middleware, "zenoh": None if self.zenoh is None else self.zenoh.describe(),
                "members": [m.describe() for m in self.members()]}  # fmt: skip


def _positive(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
        raise ParameterError(f"{where} must be a positive number, got {value!r}")
    return float(value)


def _pose(where: str, value: Any) -> tuple[float, float, float]:
    if isinstance(value, str) or not isinstance(value, Sequence) or len(value) != 3:
        raise ParameterError(f"{where} must be a pose [x, y, theta] (m, m, rad), got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ParameterError(f"{where} must be a pose of three finite numbers [x, y, theta], got {value!r}")
        out.append(float(v))
    return out[0], out[1], out[2]


def _frame(where: str, value: Any) -> str:
    if not isinstance(value, str) or not value.strip() or value.strip() != value:
        raise ParameterError(f"{where} must be a frame id (a non-empty string without spaces around), got {value!r}")
    return value


def _member(where: str, name: str, table: Mapping[str, Any], x0: tuple[float, float, float]) -> Member:
    ns = table.get("namespace")
    if not isinstance(ns, str) or not ns.strip("/"):
        raise ParameterError(f"{where}.namespace (its robot's ROS 2 namespace, e.g. 'minilab1') is required with "
                             f"a [ros2] table, got {ns!r}")  # fmt: skip
    ns = ns.strip("/")
    topic_name(ns, "odom")  # a namespace that makes no valid ROS name is refused here
    remap = table.get("remap", {})
    if not isinstance(remap, Mapping):
        raise ParameterError(f"{where}.remap must be a table {{cmd_vel = '...', odom = '...'}}, got {remap!r}")
    unknown = sorted(set(remap) - _REMAP)
    if unknown:
        raise ParameterError(f"{where}.remap has unknown keys {unknown}; known: {sorted(_REMAP)}")
    topics = {}
    for key in ("odom", "cmd_vel"):
        target = remap.get(key, key)
        if not isinstance(target, str):
            raise ParameterError(f"{where}.remap.{key} must be a topic name, got {target!r}")
        try:
            topics[key] = topic_name(ns, target)
        except ParameterError as exc:
            raise ParameterError(f"{where}.remap.{key}: {exc}") from None
    stamped = table.get("twist_stamped", False)
    if not isinstance(stamped, bool):
        raise ParameterError(f"{where}.twist_stamped must be true or false, got {stamped!r}")
    origin = table.get("odom_origin")
    return Member(name=name, namespace=ns, odom=topics["odom"], cmd_vel=topics["cmd_vel"],
                  pose2d=topic_name(ns, "pose2d"), state=topic_name(ns, "dmpc/state"),
                  record=topic_name(ns, "dmpc/record"), x0=x0,
                  odom_origin=None if origin is None else _pose(f"{where}.odom_origin", origin),
                  twist_stamped=stamped)  # fmt: skip


def _zenoh(where: str, table: Any, required: bool) -> ZenohRoute | None:
    if table is None:
        if required:
            raise ParameterError(f"{where}: middleware = 'zenoh' needs a [ros2.zenoh] table with connect = "
                                 "['host:port', ...] (the robots' Zenoh router)")  # fmt: skip
        return None
    if not isinstance(table, Mapping):
        raise ParameterError(f"{where} must be a table (connect, route, bridge_namespace)")
    bad = sorted(set(table) - _ZENOH)
    if bad:
        raise ParameterError(f"{where} has unknown keys {bad}; known: {sorted(_ZENOH)}")
    connect = table.get("connect")
    ok = isinstance(connect, list) and connect and all(isinstance(c, str) and c.rpartition(":")[2].isdigit()
                                                        for c in connect)  # fmt: skip
    if not ok:
        raise ParameterError(f"{where}.connect must be a list of 'host:port' endpoints, got {connect!r}")
    route = table.get("route", "rmw_zenoh")
    if route not in ("rmw_zenoh", "bridge"):
        raise ParameterError(f"{where}.route must be 'rmw_zenoh' or 'bridge', got {route!r}")
    ns = table.get("bridge_namespace", "/")
    if not isinstance(ns, str):
        raise ParameterError(f"{where}.bridge_namespace must be a string, got {ns!r}")
    return ZenohRoute(tuple(connect), route, ns)


def _start_pose(where: str, x0: Sequence[float]) -> tuple[float, float, float]:
    """Return a member's world pose from its ``x0``: a pose, ``(x, y)`` heading 0, or ``(x,)`` on the x axis."""
    vals = [float(v) for v in x0]
    if len(vals) >= 3:
        return vals[0], vals[1], vals[2]
    if len(vals) == 2:
        return vals[0], vals[1], 0.0
    if len(vals) == 1:
        return vals[0], 0.0, 0.0
    raise ParameterError(f"{where}.x0 gives no position")


def parse_ros2(
    where: str,
    table: Mapping[str, Any],
    agents: Sequence[Mapping[str, Any]],
    leader: Mapping[str, Any] | None,
    leader_pose: tuple[float, float, float] | None = None,
) -> Ros2Settings:
    """Check the ``[ros2]`` table and the members' ROS 2 keys of a fleet file.

    Parameters
    ----------
    where : str
        The file's name (for messages).
    table : mapping
        The ``[ros2]`` table.
    agents : sequence of mapping
        The ``[[agents]]`` tables (their ``x0`` already checked by the fleet loader).
    leader : mapping, optional
        The ``[leader]`` table.
    leader_pose : tuple of float, optional
        The leader's reference pose at ``t = 0`` (the default of its ``x0``).

    Returns
    -------
    Ros2Settings

    Raises
    ------
    ParameterError
        An unknown or invalid key (named), a member without a namespace, two members on one namespace
        or one topic, a leader without ``x0`` when its reference has no pose.
    """
    w = f"{where}: ros2"
    if not isinstance(table, Mapping):
        raise ParameterError(f"{w} must be a table")
    unknown = sorted(set(table) - ROS2_KEYS)
    if unknown:
        raise ParameterError(f"{w} has unknown keys {unknown}; known: {sorted(ROS2_KEYS)}")
    domain = table.get("domain")
    if domain is not None:
        domain = check_domain(f"{w}.domain", domain)
    members = []
    for i, a in enumerate(agents):
        members.append(_member(f"{where}: agents[{i}]", str(i), a, _start_pose(f"{where}: agents[{i}]", a["x0"])))
    lead = None
    if leader is not None:
        if "x0" in leader:
            pose = _pose(f"{where}: leader.x0", leader["x0"])
        elif leader_pose is not None:
            pose = leader_pose
        else:
            raise ParameterError(f"{where}: leader.x0 (its robot's world pose at the start) is required with a "
                                 "[ros2] table when its reference gives no pose")  # fmt: skip
        lead = _member(f"{where}: leader", "leader", leader, pose)
    everyone = [*members, *([lead] if lead else [])]
    seen: dict[str, str] = {}
    for m in everyone:
        for topic in (m.odom, m.cmd_vel, m.state):
            if topic in seen and seen[topic] != m.name:
                raise ParameterError(f"{where}: members {seen[topic]} and {m.name} share the topic {topic}: give "
                                     "each robot its own namespace")  # fmt: skip
            seen[topic] = m.name
    disc = table.get("discovery")
    discovery = None
    if disc is not None:
        if not isinstance(disc, Mapping):
            raise ParameterError(f"{w}.discovery must be a table (interface, peers, multicast)")
        bad = sorted(set(disc) - _DISCOVERY)
        if bad:
            raise ParameterError(f"{w}.discovery has unknown keys {bad}; known: {sorted(_DISCOVERY)}")
        discovery = Discovery(interface=disc.get("interface"), peers=tuple(disc.get("peers", ())),
                              multicast=disc.get("multicast"),
                              max_participants=disc.get("max_participants", 100))  # fmt: skip
    middleware = table.get("middleware", "dds")
    if middleware not in MIDDLEWARES:
        raise ParameterError(f"{w}.middleware must be one of {MIDDLEWARES}, got {middleware!r}")
    zenoh = _zenoh(f"{w}.zenoh", table.get("zenoh"), required=middleware == "zenoh")
    return Ros2Settings(
        agents=tuple(members), leader=lead, domain=domain, middleware=middleware, zenoh=zenoh,
        v_max=_positive(f"{w}.v_max", table.get("v_max", 0.8)),
        omega_max=_positive(f"{w}.omega_max", table.get("omega_max", 2.0)),
        odom_frame=_frame(f"{w}.odom_frame", table.get("odom_frame", "odom")),
        base_frame=_frame(f"{w}.base_frame", table.get("base_frame", "base_link")),
        rate=None if table.get("rate") is None else _positive(f"{w}.rate", table["rate"]),
        watchdog=_positive(f"{w}.watchdog", table.get("watchdog", 0.5)),
        start_timeout=_positive(f"{w}.start_timeout", table.get("start_timeout", 10.0)),
        max_skew=_positive(f"{w}.max_skew", table.get("max_skew", 0.1)),
        discovery=discovery,
    )  # fmt: skip
