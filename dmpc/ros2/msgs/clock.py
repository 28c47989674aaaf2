"""ROS 2 time (``builtin_interfaces/msg/Time``) to and from seconds and nanoseconds.

ROS 2 semantics (``rclcpp::Time``): a time is an integer number of nanoseconds
``ns``; its message is ``sec = floor(ns / 1e9)`` (int32) and
``nanosec = ns - sec * 1e9`` (uint32, ``0 <= nanosec < 1e9``), so -1.7 s is
``sec=-2, nanosec=300000000``.  A message with ``nanosec >= 1e9`` is malformed
and refused; a time outside the int32 seconds range cannot be written and is refused.
"""

from __future__ import annotations

import math
import time

from ...errors import ParameterError
from .spec import check_int
from .std import Time

__all__ = ["NS_PER_S", "now", "time_from_ns", "time_from_seconds", "time_to_ns", "time_to_seconds"]

#: Nanoseconds per second.
NS_PER_S = 1_000_000_000


def time_from_ns(ns: int) -> Time:
    """Return the ``Time`` of ``ns`` nanoseconds (since the epoch of the clock).

    Raises
    ------
    ParameterError
        ``ns`` is not an integer, or its seconds do not fit an int32.
    """
    ns = check_int("time (ns)", ns, "int64")
    sec, nanosec = divmod(ns, NS_PER_S)
    return Time(sec=check_int("Time.sec", sec, "int32"), nanosec=nanosec)


def time_from_seconds(seconds: float) -> Time:
    """Return the ``Time`` of ``seconds`` (a float, rounded to the nearest nanosecond)."""
    value = float(seconds)
    if not math.isfinite(value):
        raise ParameterError(f"a ROS 2 time must be finite, got {seconds!r} s")
    if abs(value) > 2**31 + 1:
        raise ParameterError(f"time {value!r} s does not fit a ROS 2 Time (int32 seconds)")
    return time_from_ns(round(value * NS_PER_S))


def time_to_ns(stamp: Time) -> int:
    """Return ``stamp`` in nanoseconds.

    Raises
    ------
    ParameterError
        ``stamp.nanosec`` is not in ``[0, 1e9)`` or ``stamp.sec`` is not an int32 (a malformed time).
    """
    sec = check_int("Time.sec", stamp.sec, "int32")
    nanosec = check_int("Time.nanosec", stamp.nanosec, "uint32")
    if nanosec >= NS_PER_S:
        raise ParameterError(f"Time.nanosec = {nanosec} must be below 1e9 (a malformed ROS 2 time)")
    return sec * NS_PER_S + nanosec


def time_to_seconds(stamp: Time) -> float:
    """Return ``stamp`` in seconds (a float: exact to about 0.2 us for present-day wall times)."""
    return time_to_ns(stamp) / NS_PER_S


def now() -> Time:
    """Return the wall-clock time now (``time.time_ns()``), as a ROS 2 node's system clock does."""
    return time_from_ns(time.time_ns())
