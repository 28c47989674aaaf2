"""ROS 2 names and their DDS spellings.

A ROS 2 topic ``/minilab1/cmd_vel`` is the DDS topic ``rt/minilab1/cmd_vel``
(``rt/`` + the fully qualified name without its leading slash), and the ROS
type ``geometry_msgs/msg/Twist`` is the DDS type
``geometry_msgs::msg::dds_::Twist_`` (what ``rmw_cyclonedds_cpp`` and
``rmw_fastrtps_cpp`` announce; ``rmw_zenoh`` puts the same type name in its key
expressions).

Names are checked with the rules of ``rcl_validate_topic_name`` and
``rmw_validate_full_topic_name`` (ROS 2's ``rcl`` and ``rmw`` packages): tokens
of letters, digits and underscores separated by single slashes, no token
starting with a digit, no trailing slash, at most :data:`MAX_NAME_LENGTH`
characters once qualified.  dmpc has no node, so a relative name
(``minilab1/odom``) resolves in the root namespace, as it does for a node in
``/``; private (``~``) names and substitutions (``{node}``) have nothing to
resolve against and are refused.

This module needs no third-party package.
"""

from __future__ import annotations

import re

from ...errors import ParameterError

__all__ = [
    "MAX_NAME_LENGTH",
    "dds_topic_name",
    "dds_type_name",
    "normalize_type_name",
    "ros_topic_from_dds",
    "ros_type_from_dds",
    "topic_name",
    "validate_topic_name",
]

#: ``RMW_TOPIC_MAX_NAME_LENGTH`` (rmw): 255 characters less 8 kept for the middleware's prefixes.
MAX_NAME_LENGTH = 255 - 8

_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_TYPE = re.compile(r"([A-Za-z][A-Za-z0-9_]*)/(?:(msg)/)?([A-Z][A-Za-z0-9]*)")
_DDS_TYPE = re.compile(r"([A-Za-z][A-Za-z0-9_]*)::msg::dds_::([A-Z][A-Za-z0-9]*)_")


def validate_topic_name(name: str) -> str:
    """Return the fully qualified form of the ROS 2 topic name ``name``, or raise.

    Parameters
    ----------
    name : str
        A ROS 2 topic name: absolute (``/minilab1/cmd_vel``) or relative to the root
        namespace (``minilab1/cmd_vel``).

    Returns
    -------
    str
        The fully qualified name (with its leading slash).

    Raises
    ------
    ParameterError
        ``name`` is not a string, is empty, contains a character other than letters, digits,
        ``_`` and ``/``, has an empty token (``//``, a trailing ``/``), a token that starts with a
        digit, or is longer than :data:`MAX_NAME_LENGTH` once qualified.
    """
    if not isinstance(name, str):
        raise ParameterError(f"a ROS 2 topic name must be a string, got {type(name).__name__} {name!r}")
    if not name or name == "/":
        raise ParameterError(f"a ROS 2 topic name must name a topic, got {name!r}")
    if "~" in name or "{" in name or "}" in name:
        raise ParameterError(f"ROS 2 topic name {name!r}: private names (~) and substitutions ({{...}}) need a "
                             "node to resolve against; give the fully qualified name (/namespace/topic)")  # fmt: skip
    full = name if name.startswith("/") else "/" + name
    for token in full[1:].split("/"):
        if not token:
            raise ParameterError(f"ROS 2 topic name {name!r} has an empty token (a repeated or trailing '/')")
        if not _TOKEN.fullmatch(token):
            reason = "starts with a digit" if token[0].isdigit() else "has a character other than [A-Za-z0-9_]"
            raise ParameterError(f"ROS 2 topic name {name!r}: token {token!r} {reason}")
    if len(full) > MAX_NAME_LENGTH:
        raise ParameterError(f"ROS 2 topic name {name!r} is {len(full)} characters long, at most "
                             f"{MAX_NAME_LENGTH} are allowed")  # fmt: skip
    return full


def topic_name(namespace: str, name: str) -> str:
    """Return the fully qualified topic ``name`` in ``namespace`` (``"minilab1"``, ``"odom"``: ``/minilab1/odom``).

    ``namespace`` may be ``""`` or ``"/"`` (the root namespace) and may have a leading slash;
    ``name`` is relative to it (a leading slash makes it absolute, as in ROS: the namespace is then
    ignored).  The result is checked with :func:`validate_topic_name`.
    """
    if not isinstance(namespace, str) or not isinstance(name, str):
        raise ParameterError(f"namespace and name must be strings, got {namespace!r} and {name!r}")
    if name.startswith("/"):
        return validate_topic_name(name)
    base = namespace.strip("/")
    return validate_topic_name(f"/{base}/{name}" if base else f"/{name}")


def dds_topic_name(name: str) -> str:
    """Return the DDS topic of the ROS 2 topic ``name``: ``"/minilab1/cmd_vel"`` -> ``"rt/minilab1/cmd_vel"``."""
    return "rt" + validate_topic_name(name)


def ros_topic_from_dds(dds_name: str) -> str:
    """Inverse of :func:`dds_topic_name`: ``"rt/minilab1/cmd_vel"`` -> ``"/minilab1/cmd_vel"``.

    Raises
    ------
    ParameterError
        ``dds_name`` is not a ROS 2 topic (it has no ``rt/`` prefix, or what follows is not a ROS name).
    """
    if not isinstance(dds_name, str) or not dds_name.startswith("rt/"):
        raise ParameterError(f"DDS topic {dds_name!r} is not a ROS 2 topic (no 'rt/' prefix)")
    return validate_topic_name(dds_name[2:])


def normalize_type_name(ros_type: str) -> str:
    """Return the ROS 2 type name ``pkg/msg/Name`` of ``ros_type`` (``pkg/msg/Name`` or ``pkg/Name``).

    Raises
    ------
    ParameterError
        ``ros_type`` is not a message type name.
    """
    match = _TYPE.fullmatch(ros_type) if isinstance(ros_type, str) else None
    if match is None:
        raise ParameterError(f"{ros_type!r} is not a ROS 2 message type name (package/msg/Name, "
                             "e.g. 'geometry_msgs/msg/Twist')")  # fmt: skip
    return f"{match.group(1)}/msg/{match.group(3)}"


def dds_type_name(ros_type: str) -> str:
    """Return the DDS type of a ROS 2 type: ``"geometry_msgs/msg/Twist"`` -> ``"geometry_msgs::msg::dds_::Twist_"``."""
    package, _, name = normalize_type_name(ros_type).split("/")
    return f"{package}::msg::dds_::{name}_"


def ros_type_from_dds(dds_type: str) -> str:
    """Inverse of :func:`dds_type_name`: ``"geometry_msgs::msg::dds_::Twist_"`` -> ``"geometry_msgs/msg/Twist"``.

    Raises
    ------
    ParameterError
        ``dds_type`` is not the DDS spelling of a ROS 2 message type.
    """
    match = _DDS_TYPE.fullmatch(dds_type) if isinstance(dds_type, str) else None
    if match is None:
        raise ParameterError(f"{dds_type!r} is not the DDS name of a ROS 2 message type "
                             "(package::msg::dds_::Name_)")  # fmt: skip
    return f"{match.group(1)}/msg/{match.group(2)}"
