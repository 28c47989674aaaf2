"""The ``dmpc_msgs`` ROS 2 interface package shipped inside dmpc (``dmpc/ros2/dmpc_msgs``).

It is a real ``ament_cmake`` interface package (``package.xml`` format 3,
``CMakeLists.txt`` with ``rosidl_generate_interfaces``, ``msg/*.msg``): copy it
into a colcon workspace (:func:`package_path` says where it is) and
``colcon build --packages-select dmpc_msgs`` to use dmpc's messages from a ROS 2
installation.  dmpc itself reads the ``.msg`` files from here.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from ...errors import ParameterError

__all__ = ["MESSAGES", "PACKAGE", "msg_text", "package_path"]

#: The package name.
PACKAGE = "dmpc_msgs"
#: Its message types, in dependency order.
MESSAGES = ("Extra", "AgentState", "StepRecord")


def package_path() -> Path:
    """Return the directory of the ``dmpc_msgs`` package (``package.xml``, ``CMakeLists.txt``, ``msg/``)."""
    return Path(str(resources.files("dmpc.ros2") / PACKAGE))


def msg_text(name: str) -> str:
    """Return the text of ``msg/<name>.msg`` of ``dmpc_msgs`` (``name`` one of :data:`MESSAGES`)."""
    if name not in MESSAGES:
        raise ParameterError(f"dmpc_msgs has no message {name!r}; it has {list(MESSAGES)}")
    return (package_path() / "msg" / f"{name}.msg").read_text(encoding="utf-8")
