"""Fast construction of the frozen, slotted records the loop makes every agent-step.

A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__`` (looked up and called per
field); on the per-agent path, where a message, an inbox and a step record are made for every agent at
every step, that is a measurable share of the step.  :func:`maker` returns a constructor that sets the
slots directly (the slots' own descriptors, called from one generated straight-line function, as
:mod:`dataclasses` generates ``__init__``), with every field given positionally: the same object, for
records without ``__post_init__``.

A class may put a data descriptor of its own in front of a slot (a field formed on first read, say); such a
descriptor names the slot it stands for as its ``raw_slot`` attribute, and :func:`maker` sets that slot itself
(the value given is stored as it is, as the descriptor's ``__set__`` would store it).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["maker"]

R = TypeVar("R")


def maker(cls: type[R]) -> Callable[..., R]:
    """Return ``make(*values)``: ``cls(*values)`` for a frozen ``slots=True`` dataclass, every field given.

    Parameters
    ----------
    cls : type
        A dataclass made with ``frozen=True, slots=True`` and without ``__post_init__``.

    Returns
    -------
    callable
        ``make(v_1, ..., v_F)``, the fields in their declared order (no defaults are filled in).

    Raises
    ------
    TypeError
        If ``cls`` is not such a dataclass.
    """
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" not in cls.__dict__ or hasattr(cls, "__post_init__"):
        raise TypeError(f"maker() needs a frozen, slotted dataclass without __post_init__, got {cls.__name__}")
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    scope: dict[str, Any] = {"_new_": object.__new__, "_cls_": cls}
    descriptors = [getattr(cls, name) for name in names]
    scope.update({f"_put{i}_": getattr(d, "raw_slot", d).__set__ for i, d in enumerate(descriptors)})
    # One straight-line function per record type, its arguments the fields (as dataclasses writes __init__):
    # no loop and no packing; a missing or extra value is Python's own TypeError naming the fields.
    body = "".join(f"    _put{i}_(_obj_, {name})\n" for i, name in enumerate(names))
    exec(f"def make({', '.join(names)}):\n    _obj_ = _new_(_cls_)\n{body}    return _obj_\n", scope)
    make = scope["make"]
    make.__doc__ = f"Return ``{cls.__name__}(*values)`` (every field given, in order)."
    return make
