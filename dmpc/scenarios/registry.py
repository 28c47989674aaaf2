"""Registry of named, reproducible scenarios, with declared, typed parameters.

A scenario is a function ``run(**params) -> dict[label, result]`` registered
with its parameters (:class:`Param`: name, type, default, meaning).
:func:`run` (and ``dmpc run NAME --set KEY=VALUE``) checks the overrides
against the declaration (unknown names and values of the wrong type are
refused, naming the key and the expected type), fills in the defaults and
calls the function with every parameter; ``dmpc show NAME`` prints the
declaration.  Every result object offers ``save(path)``, ``plot()``,
``summary()`` and ``meta``.  A scenario may also provide
``figures(results) -> dict[name, Figure]`` for composite, thesis-style figures.
"""

from __future__ import annotations

import ast
import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..validation import numbers

__all__ = ["Param", "Scenario", "get", "names", "register", "run"]

RunFunction = Callable[..., dict[str, Any]]
FigureFunction = Callable[[dict[str, Any]], dict[str, Any]]

#: Parameter kinds and what they accept, in words.
KINDS = {
    "int": "an integer",
    "float": "a number",
    "bool": "true or false",
    "str": "a string",
    "choice": "one of the choices",
    "choices": "a subset of the choices (a name or a list of names)",
    "ints": "an integer or a list of integers",
    "array": "a number or a (nested) list of numbers",
}


@dataclass(frozen=True)
class Param:
    """One declared scenario parameter.

    Attributes
    ----------
    name : str
        Keyword name (``--set NAME=VALUE``).
    kind : str
        One of :data:`KINDS`.
    default : object
        Default value (``None`` allowed when ``optional``).
    help : str
        Meaning, with units.
    choices : tuple of str, optional
        Allowed values of a ``choice`` / ``choices`` parameter.
    optional : bool
        ``None`` (``--set NAME=none``) is accepted.
    """

    name: str
    kind: str
    default: Any
    help: str
    choices: tuple[str, ...] | None = None
    optional: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ParameterError(f"parameter {self.name!r}: kind must be one of {sorted(KINDS)}, got {self.kind!r}")

    @property
    def short_type(self) -> str:
        """A compact type name for tables (``int``, ``float``, ``ints``, ``array``, ``{a|b}``...)."""
        base = {"ints": "int|list", "choices": "list of"}.get(self.kind, self.kind)
        if self.choices:
            base = ("{" if self.kind == "choice" else "list of {") + "|".join(self.choices) + "}"
        return base + ("|none" if self.optional else "")

    @property
    def type_text(self) -> str:
        """The accepted values in words."""
        text = KINDS[self.kind]
        if self.choices:
            text = f"{text}: {', '.join(self.choices)}"
        return text + (" or none" if self.optional else "")

    def _bad(self, value: Any) -> ParameterError:
        return ParameterError(f"{self.name} expects {self.type_text}, got {value!r}")

    def _unknown(self, value: Any, bad: list[Any]) -> ParameterError:
        return ParameterError(f"{self.name} expects {self.type_text}, got {value!r} (unknown {self.name}: "
                              f"{', '.join(map(repr, bad))})")  # fmt: skip

    def parse(self, text: str) -> Any:
        """Convert the command-line text of ``--set NAME=TEXT`` (raises naming the key and the type)."""
        text = text.strip()
        if self.optional and text.lower() in ("none", "null"):
            return None
        if self.kind == "str" or (self.kind in ("choice", "choices") and not text.startswith(("[", "("))):
            return self.check(text)
        if self.kind == "bool":
            if text.lower() in ("true", "1", "yes", "on"):
                return True
            if text.lower() in ("false", "0", "no", "off"):
                return False
            raise self._bad(text)
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            raise self._bad(text) from None
        return self.check(value)

    def check(self, value: Any) -> Any:
        """Validate a Python value for this parameter and return it (normalised)."""
        if value is None:
            if self.optional:
                return None
            raise self._bad(value)
        kind = self.kind
        if kind == "int":
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise self._bad(value)
            return int(value)
        if kind == "float":
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise self._bad(value)
            if not (abs(value) < 1e300 and np.isfinite(float(value))):
                raise ParameterError(f"{self.name} must be finite, got {value!r}")
            return float(value)
        if kind == "bool":
            if not isinstance(value, (bool, np.bool_)):
                raise self._bad(value)
            return bool(value)
        if kind == "str":
            if not isinstance(value, str):
                raise self._bad(value)
            return value
        if kind == "choice":
            if not isinstance(value, str) or value not in (self.choices or ()):
                raise self._unknown(value, [value])
            return value
        if kind == "choices":
            items = [value] if isinstance(value, str) else list(value) if isinstance(value, Sequence) else None
            if items is None:
                raise self._bad(value)
            bad = [v for v in items if not isinstance(v, str) or v not in (self.choices or ())]
            if bad:
                raise self._unknown(value, bad)
            return items
        if kind == "ints":
            items = [value] if not isinstance(value, (list, tuple)) else list(value)
            if not items or any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) for v in items):
                raise self._bad(value)
            return [int(v) for v in items] if isinstance(value, (list, tuple)) else int(value)
        try:
            arr = numbers(self.name, value, "a number or a (nested) list of numbers")
        except (ParameterError, TypeError, ValueError):
            raise self._bad(value) from None
        if not np.all(np.isfinite(arr)):
            raise ParameterError(f"{self.name} must be finite, got {value!r}")
        return value


@dataclass(frozen=True)
class Scenario:
    """A named experiment.

    Attributes
    ----------
    name : str
        Name used by ``dmpc run NAME`` and :func:`run`.
    description : str
        One line shown by ``dmpc list``.
    function : callable
        ``function(**params) -> dict[str, result]``, called with every declared parameter.
    params : tuple of Param
        The declared parameters.
    figures : callable or None
        ``figures(results) -> dict[str, Figure]``; ``None`` means one ``result.plot()`` per result.
    reference : str
        What the scenario reproduces (thesis section and figures), or ``""``.
    """

    name: str
    description: str
    function: RunFunction
    params: tuple[Param, ...] = field(default_factory=tuple)
    figures: FigureFunction | None = None
    reference: str = ""

    def param(self, name: str) -> Param:
        """Return the declaration of parameter ``name`` (unknown names raise, listing the known ones)."""
        for p in self.params:
            if p.name == name:
                return p
        raise ParameterError(f"unknown override {name!r}: scenario {self.name!r} has no parameter {name!r}; known: "
                             f"{', '.join(p.name for p in self.params)} (see `dmpc show {self.name}`)")  # fmt: skip

    def resolve(self, overrides: Mapping[str, Any]) -> dict[str, Any]:
        """Every parameter: the defaults with the checked ``overrides``."""
        values = {p.name: p.default for p in self.params}
        for key, value in overrides.items():
            values[key] = self.param(key).check(value)
        return values

    def run(self, **overrides: Any) -> dict[str, Any]:
        """Run with ``overrides`` (checked against the declaration)."""
        return self.function(**self.resolve(overrides))


_REGISTRY: dict[str, Scenario] = {}


def register(
    name: str,
    description: str,
    *,
    params: Sequence[Param] = (),
    figures: FigureFunction | None = None,
    reference: str = "",
) -> Callable[[RunFunction], RunFunction]:
    """Register the decorated function as scenario ``name``.

    Parameters
    ----------
    name : str
        Unique scenario name (kebab-case, e.g. ``"thesis-ch3-si"``).
    description : str
        One-line description.
    params : sequence of Param
        Every parameter the function takes, with type, default and meaning
        (none: the scenario takes no overrides).
    figures : callable, optional
        Builds composite figures from the results.
    reference : str, optional
        Thesis section / figures reproduced.

    Returns
    -------
    callable
        The decorator; the decorated function checks its keyword arguments
        against ``params`` and fills in the defaults (called directly or through :func:`run`).
    """
    names_ = [p.name for p in params or ()]
    if len(set(names_)) != len(names_):
        raise ParameterError(f"scenario {name!r} declares a parameter twice: {names_}")

    def decorator(fn: RunFunction) -> RunFunction:
        if name in _REGISTRY:
            raise ParameterError(f"scenario name {name!r} is already registered")
        scenario = Scenario(name, description, fn, tuple(params), figures, reference)
        _REGISTRY[name] = scenario

        @functools.wraps(fn)
        def checked(**overrides: Any) -> dict[str, Any]:
            return scenario.run(**overrides)

        return checked

    return decorator


def names() -> list[str]:
    """Return the registered scenario names, sorted."""
    return sorted(_REGISTRY)


def get(name: str) -> Scenario:
    """Return the scenario called ``name``.

    Raises
    ------
    ParameterError
        If no scenario has that name; the message lists the known names.
    """
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ParameterError(f"unknown scenario {name!r}; known scenarios: {', '.join(names())}") from None


def run(name: str, **overrides: Any) -> dict[str, Any]:
    """Run scenario ``name`` with keyword ``overrides`` (checked against its declared parameters)."""
    return get(name).run(**overrides)
