"""The independent side of the ROS 2 wire tests: rosbags' type store, and random messages for both sides.

``reference_typestore()`` is rosbags' ROS 2 Jazzy store with ``dmpc_msgs``
registered from the shipped ``.msg`` files by rosbags' own parser: it knows
every type dmpc has a class for, without dmpc's field tables.

``values(cls)`` is a hypothesis strategy for the field values of a message
(a plain tree: dicts, lists, numbers, strings), which ``ours(cls, tree)`` and
``theirs(store, type, tree)`` turn into dmpc's and rosbags' message objects.
Random values include NaN, infinities, empty and odd-length strings and
sequences, so alignment and padding are exercised.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from typing import Any

import numpy as np
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from dmpc.ros2.msgs import message_class, msg_text
from dmpc.ros2.msgs.package import MESSAGES
from dmpc.ros2.msgs.spec import INT_RANGES

_DTYPES = {"float64": np.float64, "float32": np.float32, "int8": np.int8, "uint8": np.uint8, "int16": np.int16,
           "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64,
           "bool": np.bool_}  # fmt: skip

TEXT = st.text(alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=9)


def reference_typestore():
    """rosbags' Jazzy type store plus ``dmpc_msgs`` parsed from the shipped ``.msg`` files."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for name in MESSAGES:
        store.register(get_types_from_msg(msg_text(name), f"dmpc_msgs/msg/{name}"))
    return store


def _scalar(ros_type: str, string_bound: int = 0) -> st.SearchStrategy:
    if ros_type == "string":
        return TEXT if not string_bound else TEXT.filter(lambda s: len(s.encode()) <= string_bound)
    if ros_type == "bool":
        return st.booleans()
    if ros_type in ("float64", "float32"):
        return st.floats(width=64 if ros_type == "float64" else 32)
    low, high = INT_RANGES[ros_type]
    return st.integers(low, high)


def _element(field) -> st.SearchStrategy:
    return values(message_class(field.type)) if field.nested else _scalar(field.type, field.string_bound)


def values(cls: type) -> st.SearchStrategy:
    """A strategy for the field values of message class ``cls`` (a dict per message)."""
    parts = {}
    for field in cls.ros_fields():
        item = _element(field)
        if field.container == "array":
            item = st.lists(item, min_size=field.length, max_size=field.length)
        elif field.container == "sequence":
            item = st.lists(item, max_size=field.length or 5)
        parts[field.name] = item
    return st.fixed_dictionaries(parts)


def ours(cls: type, tree: dict[str, Any]) -> Any:
    """dmpc's message of class ``cls`` with the values ``tree``."""
    kwargs = {}
    for field in cls.ros_fields():
        value = tree[field.name]
        if field.nested:
            sub = message_class(field.type)
            value = [ours(sub, v) for v in value] if field.container else ours(sub, value)
        kwargs[field.name] = value
    return cls(**kwargs)


def theirs(store, ros_type: str, tree: dict[str, Any]) -> Any:
    """rosbags' message of ``ros_type`` with the values ``tree`` (built from rosbags' own field definitions)."""
    kwargs = {}
    for name, (kind, detail) in store.fielddefs[ros_type][1]:
        value = tree[name]
        if kind.name == "NAME":
            value = theirs(store, detail, value)
        elif kind.name in ("ARRAY", "SEQUENCE"):
            (item_kind, item), _ = detail
            if item_kind.name == "NAME":
                value = [theirs(store, item, v) for v in value]
            elif item[0] != "string":
                value = np.array(value, dtype=_DTYPES[item[0]])
        kwargs[name] = value
    return store.types[ros_type](**kwargs)


def tree_of(message: Any) -> Any:
    """The plain value tree of a message object (dmpc's or rosbags'), comparable with :func:`same`."""
    if dataclasses.is_dataclass(message):
        # rosbags' classes also carry the type name and the constants (upper case; ROS field names are lower case)
        return {f.name: tree_of(getattr(message, f.name)) for f in dataclasses.fields(message)
                if not f.name.startswith("_") and not f.name.isupper()}  # fmt: skip
    if isinstance(message, np.ndarray):
        return [tree_of(v) for v in message.tolist()]
    if isinstance(message, (list, tuple)):
        return [tree_of(v) for v in message]
    if isinstance(message, np.generic):
        return message.item()
    return message


def _key(value: Any) -> Any:
    """A comparison key in which NaN equals NaN (floats compared by their bits)."""
    if isinstance(value, float):
        return ("f", struct.pack("<d", value)) if not math.isnan(value) else ("f", "nan")
    if isinstance(value, dict):
        return {k: _key(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_key(v) for v in value]
    return value


def same(a: Any, b: Any) -> bool:
    """Whether two value trees are equal, NaN equal to NaN and ``-0.0`` different from ``0.0``."""
    return _key(tree_of(a)) == _key(tree_of(b))
