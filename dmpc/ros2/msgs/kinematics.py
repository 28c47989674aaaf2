"""A planar robot's pose and velocity to and from the ROS 2 messages a mobile base speaks.

- heading ``theta`` <-> ``geometry_msgs/Quaternion`` (a rotation about z);
- ``nav_msgs/Odometry`` -> :class:`OdometryPose` ``(x, y, theta)`` with its frames and stamp;
- ``(v, omega)`` -> ``geometry_msgs/Twist`` (``linear.x``, ``angular.z``; REP 103 units: m/s, rad/s);
- a pose -> ``Odometry`` and ``Pose2D`` (what a simulated base publishes).

Non-finite values are refused (``ParameterError``), never passed on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ...errors import ParameterError
from .clock import NS_PER_S, time_from_ns, time_to_ns
from .geometry import (
    Point,
    Pose,
    Pose2D,
    PoseWithCovariance,
    Quaternion,
    Twist,
    TwistStamped,
    TwistWithCovariance,
    Vector3,
)
from .nav import Odometry
from .std import Header

__all__ = [
    "OdometryPose",
    "odometry",
    "odometry_pose",
    "pose2d",
    "quaternion_from_yaw",
    "twist",
    "twist_stamped",
    "yaw_from_quaternion",
]


def _finite(name: str, value: float) -> float:
    number = float(value)
    if not math.isfinite(number):
        raise ParameterError(f"{name} must be finite, got {value!r}")
    return number


def quaternion_from_yaw(theta: float) -> Quaternion:
    """Return the unit quaternion of a rotation by ``theta`` (rad) about z: ``(0, 0, sin(theta/2), cos(theta/2))``."""
    half = 0.5 * _finite("theta", theta)
    return Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def yaw_from_quaternion(q: Quaternion) -> float:
    """Return the heading (rad, in ``[-pi, pi]``) of the orientation ``q``: its rotation about z (ZYX yaw).

    ``q`` need not be normalised (the formula is invariant to its scale).

    Raises
    ------
    ParameterError
        ``q`` has a non-finite component or is zero.
    """
    x, y, z, w = (_finite(f"quaternion.{k}", getattr(q, k)) for k in "xyzw")
    norm2 = x * x + y * y + z * z + w * w
    if norm2 == 0.0:
        raise ParameterError("the zero quaternion is not an orientation")
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


@dataclass(frozen=True)
class OdometryPose:
    """The planar pose an ``Odometry`` message reports.

    Attributes
    ----------
    x, y : float
        Position in ``frame_id`` (m).
    theta : float
        Heading in ``frame_id`` (rad, ``[-pi, pi]``).
    v, omega : float
        Forward (``twist.linear.x``, m/s) and turning (``twist.angular.z``, rad/s) velocity in
        ``child_frame_id``, as reported (a base may report NaN: check before use).
    stamp_ns : int
        ``header.stamp`` in nanoseconds.
    frame_id, child_frame_id : str
        The pose's frame (REP 105: ``odom``) and the robot's (``base_link``).
    """

    x: float
    y: float
    theta: float
    v: float
    omega: float
    stamp_ns: int
    frame_id: str
    child_frame_id: str

    @property
    def stamp(self) -> float:
        """``stamp_ns`` in seconds."""
        return self.stamp_ns / NS_PER_S


def odometry_pose(msg: Odometry) -> OdometryPose:
    """Return the planar pose of an ``Odometry`` message.

    Raises
    ------
    ParameterError
        The position or orientation has a non-finite component, the orientation is zero, or the
        stamp is malformed (``nanosec >= 1e9``).
    """
    pose = msg.pose.pose
    x = _finite("odometry pose.position.x", pose.position.x)
    y = _finite("odometry pose.position.y", pose.position.y)
    theta = yaw_from_quaternion(pose.orientation)
    twist_ = msg.twist.twist
    return OdometryPose(x, y, theta, float(twist_.linear.x), float(twist_.angular.z), time_to_ns(msg.header.stamp),
                        msg.header.frame_id, msg.child_frame_id)  # fmt: skip


def twist(v: float, omega: float) -> Twist:
    """Return the ``Twist`` of a planar base: ``v`` (m/s) in ``linear.x``, ``omega`` (rad/s) in ``angular.z``."""
    return Twist(linear=Vector3(x=_finite("v", v)), angular=Vector3(z=_finite("omega", omega)))


def twist_stamped(v: float, omega: float, stamp_ns: int, frame_id: str = "base_link") -> TwistStamped:
    """Return :func:`twist` ``(v, omega)`` stamped at ``stamp_ns`` in ``frame_id``."""
    return TwistStamped(header=Header(stamp=time_from_ns(stamp_ns), frame_id=frame_id), twist=twist(v, omega))


def odometry(
    x: float,
    y: float,
    theta: float,
    stamp_ns: int,
    *,
    v: float = 0.0,
    omega: float = 0.0,
    frame_id: str = "odom",
    child_frame_id: str = "base_link",
) -> Odometry:
    """Return the ``Odometry`` of a planar base at ``(x, y, theta)`` moving with ``(v, omega)`` (covariances zero)."""
    pose = Pose(position=Point(x=_finite("x", x), y=_finite("y", y)), orientation=quaternion_from_yaw(theta))
    return Odometry(header=Header(stamp=time_from_ns(stamp_ns), frame_id=frame_id), child_frame_id=child_frame_id,
                    pose=PoseWithCovariance(pose=pose), twist=TwistWithCovariance(twist=twist(v, omega)))  # fmt: skip


def pose2d(x: float, y: float, theta: float) -> Pose2D:
    """Return the ``Pose2D`` ``(x, y, theta)`` (m, m, rad)."""
    return Pose2D(x=_finite("x", x), y=_finite("y", y), theta=_finite("theta", theta))
