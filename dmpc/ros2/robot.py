"""A simulated robot that speaks ROS 2 as a real mobile base does: ``cmd_vel`` in, ``odom`` and ``pose2d`` out.

``dmpc ros2 robot NAME`` (:class:`SimRobot`) is the Gazebo-ROS role of the
thesis's chapters 4 and 5, without ROS: it subscribes ``/NAME/cmd_vel``
(``geometry_msgs/Twist``, or ``TwistStamped``; ROS 2's default QoS, reliable),
and publishes, at its own rate (50 Hz by default), ``/NAME/odom``
(``nav_msgs/Odometry`` in REP 105's frames ``odom`` and ``base_link``, stamped
with its sample time; reliable, as ``diff_drive_controller`` does) and
``/NAME/pose2d`` (``geometry_msgs/Pose2D``).  Like a base it

- applies its own velocity limits (``v_max``, ``omega_max``: the Minilab's 0.8 m/s
  and 2 rad/s by default) and ignores non-finite commands;
- stops when commands stop: a command older than ``cmd_timeout`` (0.5 s) is
  replaced by zero;
- reports its odometry in its odometry frame, whose world pose is
  ``odom_origin`` (``None``: the odometry frame is the world frame, so poses are
  world poses).

Physics: ``"kinematic"`` integrates the unicycle exactly over each period
(``"omni"`` drive also takes ``linear.y``); ``"mujoco"`` steps the Minilab in
MuJoCo (:class:`dmpc.plants.mujoco.MuJoCoPlant`: wheels, PI servos, torque
limits, contacts) and reports its encoder odometry.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..plants.kinematics import exact_step
from .msgs.geometry import Pose2D, Twist, TwistStamped
from .msgs.kinematics import odometry
from .msgs.names import topic_name
from .msgs.nav import Odometry
from .wire import COMMANDS, Wire

__all__ = ["DRIVES", "PHYSICS", "SimRobot", "run_robots"]

#: Physics of a simulated robot.
PHYSICS = ("kinematic", "mujoco")
#: Drives of a kinematic robot: differential (a unicycle) or omnidirectional.
DRIVES = ("diff", "omni")


def _relative(origin: tuple[float, float, float] | None, pose: np.ndarray) -> np.ndarray:
    """Return the world ``pose`` in the odometry frame whose world pose is ``origin``."""
    if origin is None:
        return pose.copy()
    ox, oy, oth = origin
    c, s = math.cos(oth), math.sin(oth)
    dx, dy = pose[0] - ox, pose[1] - oy
    return np.array([c * dx + s * dy, -s * dx + c * dy, pose[2] - oth])


class SimRobot:
    """A simulated mobile base on ROS 2 topics (see the module docstring).

    Parameters
    ----------
    wire : Wire
        Its connection.
    name : str
        Its namespace (``"minilab1"``): topics ``/<name>/cmd_vel``, ``/<name>/odom``, ``/<name>/pose2d``.
    x0 : array_like, shape (3,)
        Its world pose at the start (m, m, rad).
    physics : {"kinematic", "mujoco"}
        How it moves.
    rate : float
        Odometry rate (Hz); the physics advances one period per sample.
    v_max, omega_max : float
        Its own velocity limits (m/s, rad/s).
    cmd_timeout : float
        Seconds after the last command before it stops.
    odom_origin : tuple of float, optional
        World pose of its odometry frame (``None``: world poses).
    twist_stamped : bool
        Its commands are ``TwistStamped``.
    drive : {"diff", "omni"}
        Differential (``linear.x``, ``angular.z``) or omnidirectional (also ``linear.y``); kinematic only.
    cmd_vel, odom : str, optional
        Topic names (default ``/<name>/cmd_vel``, ``/<name>/odom``).
    odom_frame, base_frame : str
        Its frames (REP 105).
    """

    def __init__(self, wire: Wire, name: str, x0: Any = (0.0, 0.0, 0.0), *, physics: str = "kinematic",
                 rate: float = 50.0, v_max: float = 0.8, omega_max: float = 2.0, cmd_timeout: float = 0.5,
                 odom_origin: tuple[float, float, float] | None = None, twist_stamped: bool = False,
                 drive: str = "diff", cmd_vel: str | None = None, odom: str | None = None,
                 odom_frame: str = "odom", base_frame: str = "base_link"):  # fmt: skip
        if physics not in PHYSICS:
            raise ParameterError(f"physics must be one of {PHYSICS}, got {physics!r}")
        if drive not in DRIVES or (drive == "omni" and physics != "kinematic"):
            raise ParameterError(f"drive must be one of {DRIVES} ('omni' is kinematic only), got {drive!r}")
        for key, value in (("rate", rate), ("v_max", v_max), ("omega_max", omega_max), ("cmd_timeout", cmd_timeout)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ParameterError(f"{key} must be a positive number, got {value!r}")
        pose = np.asarray(x0, dtype=float).reshape(-1)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ParameterError(f"x0 must be a finite pose (x, y, theta), got {x0!r}")
        self.name = name
        self.pose = pose.copy()
        self.physics, self.drive = physics, drive
        self.rate, self.period = float(rate), 1.0 / float(rate)
        self.v_max, self.omega_max, self.cmd_timeout = float(v_max), float(omega_max), float(cmd_timeout)
        self.origin = odom_origin
        self.odom_frame, self.base_frame = odom_frame, base_frame
        self.topics = {"cmd_vel": cmd_vel or topic_name(name, "cmd_vel"), "odom": odom or topic_name(name, "odom"),
                       "pose2d": topic_name(name, "pose2d")}  # fmt: skip
        self._lock = threading.Lock()
        self._cmd = np.zeros(3)
        self._cmd_time = -math.inf
        #: Commands received, and those refused (non-finite).
        self.commands = 0
        self.refused = 0
        #: The last command received (3,): ``(linear.x, linear.y, angular.z)``, and its wall time.
        self.last_command = np.zeros(3)
        self._plant = None
        if physics == "mujoco":
            from ..plants.mujoco import MuJoCoPlant

            self._plant = MuJoCoPlant(1, control_period=self.period)
        self._t = 0.0
        self._velocity = np.zeros(3)
        self._odom_pub = wire.publisher(self.topics["odom"], Odometry, COMMANDS)
        self._pose_pub = wire.publisher(self.topics["pose2d"], Pose2D, COMMANDS)
        kind = TwistStamped if twist_stamped else Twist
        self._sub = wire.subscribe(self.topics["cmd_vel"], kind, self._on_cmd, COMMANDS)

    def _on_cmd(self, msg: Any, recv: float) -> None:
        tw = msg.twist if isinstance(msg, TwistStamped) else msg
        cmd = np.array([tw.linear.x, tw.linear.y, tw.angular.z], dtype=float)
        with self._lock:
            self.commands += 1
            if not np.all(np.isfinite(cmd)):
                self.refused += 1
                return
            self._cmd, self._cmd_time = cmd, recv
            self.last_command = cmd

    def command(self, now: float) -> np.ndarray:
        """Return the command in force at ``now``, within the robot's limits (zero after ``cmd_timeout``)."""
        with self._lock:
            cmd = self._cmd.copy() if now - self._cmd_time <= self.cmd_timeout else np.zeros(3)
        cmd[0] = min(max(cmd[0], -self.v_max), self.v_max)
        cmd[1] = 0.0 if self.drive == "diff" else min(max(cmd[1], -self.v_max), self.v_max)
        cmd[2] = min(max(cmd[2], -self.omega_max), self.omega_max)
        return cmd

    def advance(self, cmd: np.ndarray) -> None:
        """Move the robot over one period with ``cmd`` (3,) held."""
        before = self.pose.copy()
        if self._plant is not None:
            self.pose = np.asarray(self._plant.step(self._t, self.period, [self.pose], [cmd[[0, 2]]])[0], dtype=float)
        elif self.drive == "diff":
            self.pose = np.asarray(exact_step(self.pose, cmd[[0, 2]], self.period), dtype=float)
        else:
            c, s = math.cos(self.pose[2] + 0.5 * cmd[2] * self.period), math.sin(self.pose[2] + 0.5 * cmd[2] *
                                                                                  self.period)  # fmt: skip
            self.pose = self.pose + self.period * np.array([c * cmd[0] - s * cmd[1], s * cmd[0] + c * cmd[1], cmd[2]])
        self._t += self.period
        d = self.pose - before
        c, s = math.cos(before[2]), math.sin(before[2])
        self._velocity = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]]) / self.period

    def publish(self, stamp_ns: int) -> None:
        """Publish the odometry and the ``Pose2D`` of the current pose, stamped ``stamp_ns``."""
        p = _relative(self.origin, self.pose)
        v = self._velocity
        msg = odometry(p[0], p[1], p[2], stamp_ns, v=v[0], omega=v[2], frame_id=self.odom_frame,
                       child_frame_id=self.base_frame)  # fmt: skip
        msg.twist.twist.linear.y = float(v[1])
        self._odom_pub.publish(msg)
        self._pose_pub.publish(Pose2D(x=float(p[0]), y=float(p[1]), theta=float(p[2])))

    def run(self, stop: threading.Event | Any, duration: float | None = None) -> int:
        """Run in real time until ``stop`` is set (or for ``duration`` s); return the odometry samples published."""
        return run_robots([self], stop, duration)

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"type": "SimRobot", "name": self.name, "physics": self.physics, "drive": self.drive,
                "rate": self.rate, "v_max": self.v_max, "omega_max": self.omega_max, "cmd_timeout": self.cmd_timeout,
                "odom_origin": None if self.origin is None else list(self.origin), "topics": self.topics,
                "frames": [self.odom_frame, self.base_frame]}  # fmt: skip


def run_robots(robots: list[SimRobot], stop: threading.Event | Any, duration: float | None = None) -> int:
    """Run simulated robots of one rate in real time on one clock; return the odometry samples published.

    Each period every robot advances its physics by one period with the command in force and publishes
    its odometry stamped with the wall time (a loop that fell behind advances several periods at once),
    until ``stop`` (an ``Event``, or a ``_Stop``) is set or ``duration`` seconds have passed.  Several robots
    in one process (one participant) cost far less than one process each: what a 20-robot benchmark needs.

    Raises
    ------
    ParameterError
        The robots do not share one rate.
    """
    if len({r.period for r in robots}) > 1:
        raise ParameterError("robots run together on one clock must have one rate")
    flag = getattr(stop, "flag", stop)
    period = robots[0].period
    t_start = time.time()
    n = published = 0
    for r in robots:
        r.publish(time.time_ns())
    while not flag.is_set() and (duration is None or time.time() - t_start < duration):
        n += 1
        delay = t_start + n * period - time.time()
        if delay > 0 and flag.wait(delay):
            break
        now = time.time()
        behind = 0
        while t_start + (n + behind) * period <= now - period:  # behind: catch up in simulated time
            behind += 1
        n += behind
        for r in robots:
            cmd = r.command(now)
            for _ in range(behind + 1):
                r.advance(cmd)
            r.publish(time.time_ns())
            published += 1
    return published
