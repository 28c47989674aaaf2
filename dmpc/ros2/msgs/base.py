"""What makes a Cyclone DDS ``IdlStruct`` a ROS 2 message: its names, field table, definition and type hash.

A message class is a ``cyclonedds.idl.IdlStruct`` dataclass spelled as
``rosidl`` generates ROS 2 types for DDS (final extensibility, XCDR1,
``typename="pkg::msg::dds_::Name_"``, fixed arrays inline, sequences for
``T[]``), with :class:`RosMessage` as a mixin (after ``IdlStruct``: Cyclone DDS
announces the first base of a struct as its base type) and the :func:`ros_message`
decorator, which registers it under its ROS 2 type name and checks that every
field is expressible in a ``.msg`` file::

    @ros_message
    @dataclass
    @annotate.final
    class Vector3(IdlStruct, RosMessage, typename="geometry_msgs::msg::dds_::Vector3_"):
        x: types.float64 = 0.0
        ...

Its field table (:class:`~.spec.RosField`) is read from the annotations, so
the class is the one source of its layout: the complete ``ros2msg`` definition
(:mod:`.msgdef`) and the RIHS01 hash (:mod:`.rihs`) are computed from it.
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from collections.abc import Callable
from typing import Any, TypeVar

from ...errors import ParameterError
from . import msgdef, rihs
from .names import dds_type_name, normalize_type_name, ros_type_from_dds
from .spec import PRIMITIVES, RosField

try:
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl import types as idl
except ImportError as exc:  # pragma: no cover - the ros2 extra is missing
    raise ImportError("dmpc.ros2.msgs needs Cyclone DDS: pip install 'dmpc[ros2]' (cyclonedds)") from exc

__all__ = ["RosMessage", "ros_message"]

M = TypeVar("M", bound=type)

_CLASSES: dict[str, type] = {}
_FIELDS: dict[str, tuple[RosField, ...]] = {}
_BODIES: dict[str, str] = {}
#: Python types cyclonedds maps to a primitive without an annotation.
_PLAIN = {str: "string", bool: "bool", float: "float64", int: "int64"}


class RosMessage:
    """Mixin of dmpc's ROS 2 message classes: the ROS-side names, definition and type hash of the class."""

    @classmethod
    def ros_type_name(cls) -> str:
        """Return the ROS 2 type name, ``pkg/msg/Name``."""
        return ros_type_from_dds(cls.__idl_typename__)  # type: ignore[attr-defined]

    @classmethod
    def dds_type_name(cls) -> str:
        """Return the DDS type name, ``pkg::msg::dds_::Name_``."""
        return dds_type_name(cls.ros_type_name())

    @classmethod
    def ros_fields(cls) -> tuple[RosField, ...]:
        """Return the field table, in declaration order."""
        return _FIELDS[cls.ros_type_name()]

    @classmethod
    def ros_msgdef(cls) -> str:
        """Return the complete ``ros2msg`` definition (the type, then every type it uses), as bags embed it."""
        return registered_definition(cls.ros_type_name())

    @classmethod
    def ros_type_hash(cls) -> str:
        """Return the RIHS01 type hash (REP 2011, ROS 2 Jazzy and later): ``RIHS01_<sha256 hex>``."""
        return registered_hash(cls.ros_type_name())


def _field(name: str, hint: Any, owner: str) -> RosField:
    """Return the :class:`RosField` of the annotation ``hint`` of field ``name`` of ``owner``."""
    if typing.get_origin(hint) is typing.Annotated:
        meta = typing.get_args(hint)[1]
        if isinstance(meta, str) and meta in PRIMITIVES:
            return RosField(name, meta)
        if isinstance(meta, idl.bounded_str):
            return RosField(name, "string", string_bound=meta.max_length)
        if isinstance(meta, (idl.array, idl.sequence)):
            item = _field(name, meta.subtype, owner)
            if item.container:
                raise ParameterError(f"{owner}.{name}: ROS 2 has no arrays of arrays")
            if isinstance(meta, idl.array):
                return RosField(name, item.type, "array", meta.length, item.string_bound)
            return RosField(name, item.type, "sequence", meta.max_length or 0, item.string_bound)
    elif hint in _PLAIN:
        return RosField(name, _PLAIN[hint])
    elif isinstance(hint, type) and issubclass(hint, RosMessage):
        nested = hint.ros_type_name()
        if nested not in _CLASSES:
            raise ParameterError(f"{owner}.{name}: {hint.__name__} is not registered with @ros_message")
        return RosField(name, nested)
    raise ParameterError(f"{owner}.{name}: annotation {hint!r} has no ROS 2 .msg equivalent")


def ros_message(cls: M | None = None, *, definition: str | None = None) -> Any:
    """Register a message class (a :class:`RosMessage` ``IdlStruct`` dataclass) under its ROS 2 type name.

    Parameters
    ----------
    cls : type
        The class (the decorator's argument).
    definition : str, optional
        The text of the type's own ``.msg`` file (comments and constants included), embedded in bags
        instead of the definition generated from the fields; its fields must be the class's (checked by
        the tests against ``rosbags``' parser).

    Raises
    ------
    ParameterError
        The class is not a :class:`RosMessage` ``IdlStruct`` dataclass named ``pkg::msg::dds_::Name_``, a
        field has no ``.msg`` equivalent, or another class has the same ROS 2 type name.
    """

    def register(klass: M) -> M:
        if not (issubclass(klass, RosMessage) and issubclass(klass, IdlStruct) and dataclasses.is_dataclass(klass)):
            raise ParameterError(f"{klass.__name__} must be a dataclass deriving from IdlStruct and RosMessage")
        if klass.__base__ is not IdlStruct:  # cyclonedds announces __base__ as a base struct in the type information
            raise ParameterError(f"{klass.__name__}: IdlStruct must be the first base (then RosMessage), or its DDS "
                                 "type information names a base type that ROS 2 peers do not have")  # fmt: skip
        ros_type = klass.ros_type_name()  # type: ignore[attr-defined]
        if ros_type in _CLASSES and _CLASSES[ros_type] is not klass:
            raise ParameterError(f"{ros_type} is registered already (by {_CLASSES[ros_type].__qualname__})")
        hints = typing.get_type_hints(klass, include_extras=True)
        fields = tuple(_field(f.name, hints[f.name], klass.__name__) for f in dataclasses.fields(klass))
        _CLASSES[ros_type] = klass
        _FIELDS[ros_type] = fields
        _BODIES[ros_type] = definition if definition is not None else msgdef.generate_body(fields)
        return klass

    return register if cls is None else register(cls)


def registered_class(ros_type: str) -> type:
    """Return the class registered for the ROS 2 type ``ros_type`` (``pkg/msg/Name`` or ``pkg/Name``).

    Raises
    ------
    ParameterError
        No class of dmpc is that type.
    """
    name = normalize_type_name(ros_type)
    try:
        return _CLASSES[name]
    except KeyError:
        raise ParameterError(f"dmpc has no message class for {name}; known types: {sorted(_CLASSES)}") from None


def registered_classes() -> dict[str, type]:
    """Return ``{ROS 2 type name: class}`` of every message class registered so far."""
    return dict(_CLASSES)


def _lookup(table: dict[str, Any]) -> Callable[[str], Any]:
    def get(ros_type: str) -> Any:
        registered_class(ros_type)  # a clear error for an unknown type
        return table[normalize_type_name(ros_type)]

    return get


def registered_fields(ros_type: str) -> tuple[RosField, ...]:
    """Return the field table of a registered type (``ParameterError`` for another)."""
    return _lookup(_FIELDS)(ros_type)


@functools.cache
def registered_hash(ros_type: str) -> str:
    """Return the RIHS01 type hash of a registered type (``ParameterError`` for another)."""
    return rihs.type_hash(normalize_type_name(ros_type), _lookup(_FIELDS))


@functools.cache
def registered_definition(ros_type: str) -> str:
    """Return the complete ``ros2msg`` definition of a registered type (``ParameterError`` for another)."""
    return msgdef.complete_definition(normalize_type_name(ros_type), _lookup(_FIELDS), _lookup(_BODIES))
