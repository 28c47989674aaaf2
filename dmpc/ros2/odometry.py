"""A robot's odometry as the loop uses it: checked, in the world frame, sampled on the fleet's clock.

:class:`OdometryFeed` subscribes to one robot's ``nav_msgs/Odometry`` (best
effort, which matches both reliable and best-effort publishers) and keeps the
samples it accepts.

Refused samples (counted per reason in :attr:`OdometryFeed.refused`, never used)
---------------------------------------------------------------------------------
- ``"nonfinite"``: a position, orientation or velocity that is not finite, or a zero quaternion;
- ``"malformed"``: a stamp that is no ROS 2 time (``nanosec >= 1e9``);
- ``"frame"``: ``header.frame_id`` is not the fleet's ``odom_frame`` or ``child_frame_id`` not its ``base_frame``;
- ``"backwards"``: a stamp not later than the last accepted one (a replay, a reset clock, a duplicate);
- ``"ahead"``: a stamp more than ``max_skew`` seconds ahead of this machine's clock.

The clock rule
--------------
The header stamp of an odometry message is the time of its sample (the
robot's clock, which must be synchronised with the fleet's, e.g. by chrony);
receive times only measure latency.  The state of step ``k`` is the first
accepted sample stamped at or after the step's grid time ``t_k = t0 + k T``:

- an *early* sample (stamped before ``t_k``) belongs to the previous step: the
  loop waits for a later one, at most until ``t_k + T``; if none comes, it takes
  the newest accepted sample (a robot publishing slower than the fleet's rate);
- a *stale* sample (older than the watchdog timeout when it is used) is never
  passed off as new: the agent keeps its last good state, does not broadcast it
  as the state of step ``k``, and its robot gets zero Twists.

Poses are mapped to the world frame with the member's ``odom_origin`` (the
world pose of its odometry frame; none: odometry poses are world poses), and
the heading is unwrapped across accepted samples (it is continuous, as the
controllers expect).
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import DMPCError, ParameterError
from .msgs.clock import NS_PER_S, time_to_ns
from .msgs.kinematics import yaw_from_quaternion
from .msgs.nav import Odometry
from .wire import SENSOR, Wire

__all__ = ["ODOM_REFUSALS", "OdometryFeed", "OdometrySample", "PlantInterrupted", "RobotNotFound", "world_pose"]

#: Why an odometry message was refused (see the module docstring).
ODOM_REFUSALS = ("nonfinite", "malformed", "frame", "backwards", "ahead")
#: Accepted samples kept (about 1 s at 100 Hz).
HISTORY = 128


class RobotNotFound(DMPCError, TimeoutError):
    """A robot's odometry never arrived within the start timeout (the message names the topic)."""


class PlantInterrupted(Exception):
    """A wait for odometry was interrupted: the member is stopping."""


@dataclass(frozen=True)
class OdometrySample:
    """One accepted odometry sample.

    Attributes
    ----------
    stamp_ns : int
        Header stamp (ns): the sample time.
    recv : float
        Receive wall time (s).
    pose : numpy.ndarray, shape (3,)
        World pose ``(x, y, theta)``, heading unwrapped.
    velocity : numpy.ndarray, shape (2,)
        World-frame planar velocity (m/s).
    omega : float
        Turn rate (rad/s).
    """

    stamp_ns: int
    recv: float
    pose: np.ndarray
    velocity: np.ndarray
    omega: float

    @property
    def stamp(self) -> float:
        """The stamp in seconds."""
        return self.stamp_ns / NS_PER_S


def world_pose(origin: tuple[float, float, float] | None, x: float, y: float, theta: float) -> np.ndarray:
    """Return the world pose of an odometry pose, given the world pose ``origin`` of the odometry frame."""
    if origin is None:
        return np.array([x, y, theta])
    ox, oy, oth = origin
    c, s = math.cos(oth), math.sin(oth)
    return np.array([ox + c * x - s * y, oy + s * x + c * y, oth + theta])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class OdometryFeed:
    """One robot's accepted odometry, by the rules of the module docstring.

    Parameters
    ----------
    wire : Wire
        The member's connection.
    topic : str
        The odometry topic (``/minilab1/odom``).
    odom_frame, base_frame : str
        The frames every message must carry.
    origin : tuple of float, optional
        World pose of the odometry frame.
    max_skew : float
        Seconds a stamp may be ahead of this machine's clock.
    history : int, optional
        Accepted samples kept (``None``: all, as when a bag is replayed through :meth:`feed`).

    Notes
    -----
    With ``wire=None`` the feed subscribes to nothing: :meth:`feed` gives it the messages (a bag's).
    """

    def __init__(self, wire: Wire | None, topic: str, *, odom_frame: str = "odom", base_frame: str = "base_link",
                 origin: tuple[float, float, float] | None = None, max_skew: float = 0.1,
                 history: int | None = HISTORY):  # fmt: skip
        if not (isinstance(max_skew, int | float) and max_skew > 0):
            raise ParameterError(f"max_skew must be a positive number of seconds, got {max_skew!r}")
        self.topic = topic
        self.odom_frame = odom_frame
        self.base_frame = base_frame
        self.origin = origin
        self.max_skew = float(max_skew)
        self.refused: Counter[str] = Counter()
        self.received = 0
        self._cond = threading.Condition()
        self._samples: deque[OdometrySample] = deque(maxlen=history)
        self._last_stamp: int | None = None
        self._interrupted = False
        self._sub = None if wire is None else wire.subscribe(topic, Odometry, self._on_odom, SENSOR)

    # ------------------------------------------------------------------ intake (the wire's thread)
    def _refuse(self, reason: str) -> None:
        with self._cond:
            self.refused[reason] += 1

    def feed(self, msg: Any, recv: float) -> bool:
        """Take one odometry message received at wall time ``recv`` (s); return whether it was accepted."""
        before = len(self._samples), self._last_stamp
        self._on_odom(msg, recv)
        return (len(self._samples), self._last_stamp) != before

    def samples(self) -> list[OdometrySample]:
        """Return the accepted samples kept, oldest first."""
        with self._cond:
            return list(self._samples)

    def _on_odom(self, msg: Odometry, recv: float) -> None:
        self.received += 1
        try:
            stamp = time_to_ns(msg.header.stamp)
        except (ParameterError, TypeError, AttributeError):
            self._refuse("malformed")
            return
        pose, tw = msg.pose.pose, msg.twist.twist
        numbers = (pose.position.x, pose.position.y, pose.position.z, tw.linear.x, tw.linear.y, tw.angular.z)
        try:
            finite = all(math.isfinite(float(v)) for v in numbers)
            theta = yaw_from_quaternion(pose.orientation) if finite else math.nan
        except ParameterError:  # a non-finite or zero quaternion
            finite = False
        if not finite:
            self._refuse("nonfinite")
            return
        if msg.header.frame_id != self.odom_frame or msg.child_frame_id != self.base_frame:
            self._refuse("frame")
            return
        if stamp / NS_PER_S > recv + self.max_skew:
            self._refuse("ahead")
            return
        world = world_pose(self.origin, float(pose.position.x), float(pose.position.y), theta)
        with self._cond:
            if self._last_stamp is not None and stamp <= self._last_stamp:
                self.refused["backwards"] += 1
                return
            if self._samples:
                prev = float(self._samples[-1].pose[2])
                world[2] = prev + _wrap(float(world[2]) - prev)
            c, s = math.cos(world[2]), math.sin(world[2])
            vx, vy = float(tw.linear.x), float(tw.linear.y)
            velocity = np.array([c * vx - s * vy, s * vx + c * vy])
            self._samples.append(OdometrySample(stamp, recv, world, velocity, float(tw.angular.z)))
            self._last_stamp = stamp
            self._cond.notify_all()

    # ------------------------------------------------------------------ the loop's side
    def newest(self) -> OdometrySample | None:
        """Return the newest accepted sample (``None`` before the first)."""
        with self._cond:
            return self._samples[-1] if self._samples else None

    def age(self, now: float | None = None) -> float:
        """Return the seconds since the newest accepted sample's stamp (``inf`` before the first)."""
        newest = self.newest()
        if newest is None:
            return math.inf
        return (time.time() if now is None else now) - newest.stamp

    def refused_total(self) -> int:
        """Return the messages refused since the start."""
        with self._cond:
            return int(sum(self.refused.values()))

    def wait_first(self, timeout: float) -> OdometrySample:
        """Wait for the first accepted sample; raise :class:`RobotNotFound` naming the topic after ``timeout``."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not self._samples:
                remaining = deadline - time.monotonic()
                if self._interrupted:
                    raise PlantInterrupted(f"stopped while waiting for {self.topic}")
                if remaining <= 0:
                    seen = sum(self.refused.values())
                    why = (f"{seen} messages arrived and were refused ({dict(self.refused)}: check the frames, "
                           "the stamps and the clocks)" if seen else
                           "no message arrived: is the robot up, on this ROS_DOMAIN_ID, and reachable (discovery "
                           "interface, peers)?")  # fmt: skip
                    raise RobotNotFound(f"no odometry on {self.topic} (nav_msgs/msg/Odometry, DDS topic "
                                        f"rt{self.topic}) within {timeout:g} s: {why}")  # fmt: skip
                self._cond.wait(min(remaining, 0.1))
            return self._samples[-1]

    def sample_at(self, t_ns: int, deadline: float) -> OdometrySample | None:
        """Return the state sample of grid time ``t_ns`` by the clock rule (module docstring).

        Parameters
        ----------
        t_ns : int
            The step's grid time (wall clock, ns).
        deadline : float
            Wall time (s) until which to wait for a sample stamped at or after ``t_ns``.

        Returns
        -------
        OdometrySample or None
            The first accepted sample stamped at or after ``t_ns``; else, at the deadline, the newest
            accepted one (``None`` if there is none).

        Raises
        ------
        PlantInterrupted
            :meth:`interrupt` was called.
        """
        with self._cond:
            while True:
                if self._interrupted:
                    raise PlantInterrupted(f"stopped while waiting for {self.topic}")
                for s in self._samples:
                    if s.stamp_ns >= t_ns:
                        return s
                remaining = deadline - time.time()
                if remaining <= 0:
                    return self._samples[-1] if self._samples else None
                self._cond.wait(min(remaining, 0.1))

    def interrupt(self) -> None:
        """Stop waiting (a wait in progress raises :class:`PlantInterrupted`)."""
        with self._cond:
            self._interrupted = True
            self._cond.notify_all()

    def close(self) -> None:
        """Unsubscribe."""
        if self._sub is not None:
            self._sub.close()

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"topic": self.topic, "odom_frame": self.odom_frame, "base_frame": self.base_frame,
                "odom_origin": None if self.origin is None else list(self.origin), "max_skew": self.max_skew,
                "refused": dict(self.refused), "received": self.received}  # fmt: skip
