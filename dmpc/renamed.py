"""Deprecated names of a module, served for one release with a :class:`DeprecationWarning` naming the new one.

A module whose public name was renamed sets ``__getattr__ = renamed(__name__, {"Old": ("module.New", New)})``:
``module.Old`` (and ``from module import Old``) then still gives ``New``, with a warning that says what to write.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping

__all__ = ["renamed"]


def renamed(module: str, names: Mapping[str, tuple[str, object]]) -> Callable[[str], object]:
    """Return a module ``__getattr__`` serving the deprecated ``names``.

    Parameters
    ----------
    module : str
        The module's ``__name__`` (for the messages).
    names : mapping
        Old name -> (the new spelling to name in the warning, the object it now is).

    Returns
    -------
    callable
        ``__getattr__(name)``: the object of a deprecated ``name`` (after a :class:`DeprecationWarning`);
        :class:`AttributeError` for any other name.
    """

    def __getattr__(name: str) -> object:
        if name in names:
            new, obj = names[name]
            warnings.warn(f"{module}.{name} is deprecated: use {new} (the old name will be removed in a later "
                          "release)", DeprecationWarning, stacklevel=2)  # fmt: skip
            return obj
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__
