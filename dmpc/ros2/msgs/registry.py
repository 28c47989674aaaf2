"""Every ROS 2 message type dmpc has a class for, by its ROS 2 type name.

Importing this module defines them all (``builtin_interfaces``, ``std_msgs``,
``geometry_msgs``, ``nav_msgs`` and ``dmpc_msgs``), so a lookup by name finds
any of them whichever modules were imported before.
"""

from __future__ import annotations

from . import dmpc_msgs, geometry, nav, std  # noqa: F401  (defining the classes registers them)
from .base import registered_class, registered_classes, registered_definition, registered_fields, registered_hash

__all__ = ["message_class", "message_definition", "message_fields", "message_types", "type_hash"]


def message_class(ros_type: str) -> type:
    """Return dmpc's class of the ROS 2 type ``ros_type`` (``pkg/msg/Name`` or ``pkg/Name``).

    Raises
    ------
    ParameterError
        dmpc has no class for that type (the message lists the ones it has).
    """
    return registered_class(ros_type)


def message_types() -> dict[str, type]:
    """Return ``{ROS 2 type name: class}`` of every type dmpc has a class for."""
    return registered_classes()


def type_hash(ros_type: str) -> str:
    """Return the RIHS01 type hash (REP 2011) of ``ros_type``: ``"RIHS01_" + 64 hex digits``.

    ``type_hash("geometry_msgs/msg/Twist")`` is
    ``"RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"``, the hash ROS 2 Jazzy announces.

    Raises
    ------
    ParameterError
        dmpc has no class for that type.
    """
    return registered_hash(ros_type)


def message_definition(ros_type: str) -> str:
    """Return the complete ``ros2msg`` definition of ``ros_type`` (the type, then every type it uses)."""
    return registered_definition(ros_type)


def message_fields(ros_type: str) -> tuple:
    """Return the field table (:class:`~dmpc.ros2.msgs.spec.RosField` tuple) of ``ros_type``."""
    return registered_fields(ros_type)
