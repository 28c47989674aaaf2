"""Complete message definitions in rosbag2's ``ros2msg`` encoding (what bags embed as MCAP schemas).

A complete definition is the ``.msg`` text of the type, then the ``.msg`` text
of every type it uses (directly or not, each once, in the order first met),
each preceded by a line of 80 ``=`` and a line ``MSG: pkg/msg/Name``
(rosbag2's ``docs/message_definition_encoding.md``).  A reader that knows none
of the types (``mcap_ros2``, ``rosbags``, Foxglove) decodes the messages from it.

This module needs no third-party package.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from .spec import RosField

__all__ = ["SEPARATOR", "complete_definition", "generate_body"]

#: The line that precedes each dependency's definition.
SEPARATOR = "=" * 80


def generate_body(fields: Sequence[RosField]) -> str:
    """Return the ``.msg`` text of a type with ``fields`` (one ``type name`` line per field)."""
    return "".join(f.msg_line() + "\n" for f in fields)


def complete_definition(
    ros_type: str, fields_of: Callable[[str], Sequence[RosField]], body_of: Callable[[str], str]
) -> str:
    """Return the complete ``ros2msg`` definition of ``ros_type``.

    Parameters
    ----------
    ros_type : str
        The type, ``pkg/msg/Name``.
    fields_of : callable
        ``fields_of(type_name)``: the field table of a type (to find the types it uses).
    body_of : callable
        ``body_of(type_name)``: the ``.msg`` text of a type.
    """
    order: list[str] = []

    def visit(name: str) -> None:
        for field in fields_of(name):
            if field.nested and field.type != ros_type and field.type not in order:
                order.append(field.type)
                visit(field.type)

    visit(ros_type)
    parts = [body_of(ros_type).rstrip("\n") + "\n"]
    parts += [f"{SEPARATOR}\nMSG: {name}\n{body_of(name).rstrip(chr(10))}\n" for name in order]
    return "".join(parts)
