"""The field table of a ROS 2 message type: what a ``.msg`` file says, as data.

:class:`RosField` is one line of a ``.msg`` file (``float64[36] covariance``).
The type hash (:mod:`.rihs`) and the message definitions embedded in bags
(:mod:`.msgdef`) are computed from these tables; :mod:`.base` builds them from
the message classes.  This module needs no ROS 2 package.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import ParameterError

__all__ = ["INT_RANGES", "PRIMITIVES", "RosField", "check_int"]

#: The ROS 2 primitive types dmpc's messages can use (``.msg`` spelling).  Not ``byte`` and ``char``: Cyclone DDS's
#: Python ``byte`` is signed where ROS 2's is not, and ROS 2's ``char`` is not IDL's.
PRIMITIVES = frozenset({"bool", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64",
                        "float32", "float64", "string"})  # fmt: skip

#: Inclusive value range of each integer type.
INT_RANGES = {
    "int8": (-(2**7), 2**7 - 1),
    "uint8": (0, 2**8 - 1),
    "int16": (-(2**15), 2**15 - 1),
    "uint16": (0, 2**16 - 1),
    "int32": (-(2**31), 2**31 - 1),
    "uint32": (0, 2**32 - 1),
    "int64": (-(2**63), 2**63 - 1),
    "uint64": (0, 2**64 - 1),
}


def check_int(name: str, value: object, ros_type: str) -> int:
    """Return ``value`` as an ``int`` if it is an integer in the range of ``ros_type``, or raise ``ParameterError``."""
    low, high = INT_RANGES[ros_type]
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ParameterError(f"{name} must be an integer ({ros_type}), got {type(value).__name__} {value!r}")
    number = int(value)
    if not low <= number <= high:
        raise ParameterError(f"{name} = {number} is out of the {ros_type} range [{low}, {high}]")
    return number


@dataclass(frozen=True)
class RosField:
    """One field of a ROS 2 message type.

    Attributes
    ----------
    name : str
        Field name.
    type : str
        A primitive (:data:`PRIMITIVES`) or, for a nested message, its type name ``pkg/msg/Name``.
    container : str
        ``""`` (one value), ``"array"`` (fixed length ``length``) or ``"sequence"`` (at most
        ``length`` values; any number when ``length`` is 0).
    length : int
        Array length, or sequence bound (0: unbounded).
    string_bound : int
        Bound of a bounded string (``string<=N``); 0 for an unbounded string and every other type.
    """

    name: str
    type: str
    container: str = ""
    length: int = 0
    string_bound: int = 0

    def __post_init__(self) -> None:
        if self.container not in ("", "array", "sequence"):
            raise ParameterError(f"field {self.name!r}: container must be '', 'array' or 'sequence', "
                                 f"got {self.container!r}")  # fmt: skip
        if not self.nested and self.type not in PRIMITIVES:
            raise ParameterError(f"field {self.name!r}: {self.type!r} is neither a ROS 2 primitive "
                                 f"({sorted(PRIMITIVES)}) nor a message type pkg/msg/Name")  # fmt: skip
        if self.container == "array" and self.length < 1:
            raise ParameterError(f"field {self.name!r}: an array needs a length >= 1, got {self.length}")
        if self.string_bound and self.type != "string":
            raise ParameterError(f"field {self.name!r}: only a string can have a string bound")

    @property
    def nested(self) -> bool:
        """Whether the field holds a message (``type`` is ``pkg/msg/Name``)."""
        return "/" in self.type

    def msg_type(self) -> str:
        """Return the type as a ``.msg`` file writes it: ``float64[36]``, ``geometry_msgs/Pose``, ``Extra[]``..."""
        if self.nested:
            package, _, name = self.type.split("/")
            base = f"{package}/{name}"
        else:
            base = f"string<={self.string_bound}" if self.string_bound else self.type
        if self.container == "array":
            return f"{base}[{self.length}]"
        if self.container == "sequence":
            return f"{base}[<={self.length}]" if self.length else f"{base}[]"
        return base

    def msg_line(self) -> str:
        """Return the field as a line of a ``.msg`` file: ``float64[36] covariance``."""
        return f"{self.msg_type()} {self.name}"
