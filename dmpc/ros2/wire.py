"""The :class:`Wire` contract: how a ROS 2 member publishes and subscribes typed messages.

dmpc's ROS 2 transport, plant, simulated robot and recorder speak to robots
only through a :class:`Wire`.  A wire takes ROS names (``/minilab1/cmd_vel``)
and message classes (the ROS 2 types of :mod:`dmpc.ros2.msgs`) and hides the
middleware: DDS through Cyclone DDS (:mod:`dmpc.ros2.dds`, the route every
ROS 2 distribution speaks by default) or Zenoh (:mod:`dmpc.ros2.zenoh_wire`:
``rmw_zenoh`` and ``zenoh-bridge-ros2dds``).

QoS follows ROS 2's semantics (``rclcpp::QoS``): reliability, durability and a
keep-last history depth.  A best-effort reader matches both reliable and
best-effort writers, a reliable reader only reliable ones; a volatile reader
matches both durabilities.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from ..errors import DMPCError, ParameterError

__all__ = ["COMMANDS", "SENSOR", "STATE", "Publisher", "QoS", "Subscription", "Wire", "WireError"]


class WireError(DMPCError, RuntimeError):
    """The middleware refused or failed an operation (a participant, writer or reader could not be made).

    A bad argument (a topic name that is not a ROS name, a QoS out of range) is a
    :class:`~dmpc.errors.ParameterError` instead.
    """


@dataclass(frozen=True)
class QoS:
    """A ROS 2 QoS profile (the parts dmpc uses).

    Attributes
    ----------
    reliable : bool
        Reliable delivery; ``False`` is best effort.
    transient_local : bool
        Transient-local durability (late joiners get the last ``depth`` samples); ``False`` is volatile.
    depth : int
        Keep-last history depth, >= 1.
    """

    reliable: bool = True
    transient_local: bool = False
    depth: int = 10

    def __post_init__(self) -> None:
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or self.depth < 1:
            raise ParameterError(f"QoS depth must be an integer >= 1, got {self.depth!r}")

    def describe(self) -> dict[str, Any]:
        """JSON-able description (ROS 2 vocabulary)."""
        return {"reliability": "reliable" if self.reliable else "best_effort",
                "durability": "transient_local" if self.transient_local else "volatile",
                "history": "keep_last", "depth": self.depth}  # fmt: skip


#: ROS 2's default profile (``rclcpp::QoS(10)``): what ``cmd_vel`` uses.
COMMANDS = QoS(reliable=True, transient_local=False, depth=10)
#: A sensor subscription (``rclcpp::SensorDataQoS``-like, depth 10): best effort matches every odometry publisher.
SENSOR = QoS(reliable=False, transient_local=False, depth=10)
#: The agents' ``dmpc/state`` and step records: reliable, volatile, keep-last 10.
STATE = QoS(reliable=True, transient_local=False, depth=10)


@runtime_checkable
class Publisher(Protocol):
    """One topic's writer."""

    def publish(self, message: Any) -> None:
        """Send ``message`` (an instance of the publisher's message class)."""
        ...


@runtime_checkable
class Subscription(Protocol):
    """One topic's reader; the callback stops after :meth:`close`."""

    def close(self) -> None:
        """Stop delivering and release the reader."""
        ...


@runtime_checkable
class Wire(Protocol):
    """A member's connection to the ROS 2 graph.

    ``callback(message, receive_wall_time_s)`` is called from the middleware's
    thread (``receive_wall_time_s`` is ``time.time()`` at arrival); a wire
    never lets an exception of the callback escape into the middleware.
    """

    def publisher(self, topic: str, msgtype: type, qos: QoS) -> Publisher:
        """Return a publisher of ``msgtype`` on the ROS name ``topic`` (``/minilab1/cmd_vel``)."""
        ...

    def subscribe(self, topic: str, msgtype: type, callback: Callable[[Any, float], None], qos: QoS) -> Subscription:
        """Subscribe to ``topic``; ``callback(message, receive_wall_time_s)`` for every sample."""
        ...

    def close(self) -> None:
        """Close every publisher and subscription and the connection (idempotent)."""
        ...

    def describe(self) -> dict[str, Any]:
        """JSON-able description (middleware, domain, discovery), stored in the record's ``meta``."""
        ...
