"""RIHS01 type hashes (REP 2011, "Evolving Message Types"; ROS 2 Iron, Jazzy and later).

A ROS 2 participant announces, for each topic, the hash of its type (the
``type_hash`` of the DDS user data, the last part of an ``rmw_zenoh`` key
expression, ``type_description_hash`` in a bag's ``metadata.yaml``).  It is
``RIHS01_`` followed by the SHA-256 (hex) of the type's description written in
a canonical JSON form.  The description is the message
``type_description_interfaces/msg/TypeDescription``:

- ``type_description``: the type itself, ``{"type_name": "pkg/msg/Name", "fields": [...]}``;
- ``referenced_type_descriptions``: every type it uses, directly or not, once each, sorted by name.

Each field is ``{"name": ..., "type": {"type_id", "capacity", "string_capacity",
"nested_type_name"}}`` (``type_description_interfaces/msg/FieldType``): the
type id of the primitive or of a nested type (1), plus 48 for a fixed array,
96 for a bounded and 144 for an unbounded sequence; the array length or sequence
bound; the bound of a bounded string; the nested type's name (``""`` otherwise).
Default values are left out, and so are constants.  A type without fields gets
the one field ``uint8 structure_needs_at_least_one_member`` (as ``rosidl`` adds
it).  The JSON is one line, keys in the order above (not sorted), ``", "`` and
``": "`` as separators, non-ASCII characters escaped: Python's ``json.dumps``
defaults, which is what ``rosidl_generator_type_description`` writes.

This module computes the hash from field tables (:class:`~.spec.RosField`) and
needs no third-party package.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from typing import Any

from .spec import RosField

__all__ = ["FIELD_TYPE_IDS", "type_description", "type_hash"]

#: ``type_description_interfaces/msg/FieldType`` ids of the primitives (and of a nested type).
FIELD_TYPE_IDS = {
    "nested": 1, "int8": 2, "uint8": 3, "int16": 4, "uint16": 5, "int32": 6, "uint32": 7, "int64": 8, "uint64": 9,
    "float32": 10, "float64": 11, "bool": 15, "byte": 16, "string": 17, "bounded_string": 21,
}  # fmt: skip
#: What a fixed array, a bounded sequence and an unbounded sequence add to the element's type id.
_ARRAY, _BOUNDED_SEQUENCE, _SEQUENCE = 48, 96, 144
_EMPTY = (RosField("structure_needs_at_least_one_member", "uint8"),)

FieldsOf = Callable[[str], Sequence[RosField]]


def _field_type(field: RosField) -> dict[str, Any]:
    if field.nested:
        tid = FIELD_TYPE_IDS["nested"]
    elif field.string_bound:
        tid = FIELD_TYPE_IDS["bounded_string"]
    else:
        tid = FIELD_TYPE_IDS[field.type]
    if field.container == "array":
        tid += _ARRAY
    elif field.container == "sequence":
        tid += _BOUNDED_SEQUENCE if field.length else _SEQUENCE
    return {"type_id": tid, "capacity": field.length, "string_capacity": field.string_bound,
            "nested_type_name": field.type if field.nested else ""}  # fmt: skip


def _individual(ros_type: str, fields: Sequence[RosField]) -> dict[str, Any]:
    return {"type_name": ros_type,
            "fields": [{"name": f.name, "type": _field_type(f)} for f in (fields or _EMPTY)]}  # fmt: skip


def type_description(ros_type: str, fields_of: FieldsOf) -> dict[str, Any]:
    """Return the type description of ``ros_type`` (``type_description_interfaces/msg/TypeDescription`` as a dict).

    Parameters
    ----------
    ros_type : str
        The type, ``pkg/msg/Name``.
    fields_of : callable
        ``fields_of(type_name)`` returns the field table of any type (``ros_type`` and every type it uses).
    """
    referenced: dict[str, dict[str, Any]] = {}
    pending = [f.type for f in fields_of(ros_type) if f.nested]
    while pending:
        name = pending.pop()
        if name in referenced or name == ros_type:
            continue
        fields = fields_of(name)
        referenced[name] = _individual(name, fields)
        pending.extend(f.type for f in fields if f.nested)
    return {"type_description": _individual(ros_type, fields_of(ros_type)),
            "referenced_type_descriptions": [referenced[name] for name in sorted(referenced)]}  # fmt: skip


def type_hash(ros_type: str, fields_of: FieldsOf) -> str:
    """Return the RIHS01 hash of ``ros_type``: ``"RIHS01_"`` + the SHA-256 of its canonical type description."""
    text = json.dumps(type_description(ros_type, fields_of), separators=(", ", ": "), ensure_ascii=True)
    return "RIHS01_" + hashlib.sha256(text.encode()).hexdigest()
