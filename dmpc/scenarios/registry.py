"""Registry of named, reproducible scenarios.

A scenario is a function ``run(**overrides) -> dict[label, result]``.  Every
result object offers ``save(path)``, ``plot() -> matplotlib.figure.Figure``,
``summary() -> dict`` (one row of the table the CLI prints) and ``meta``.
A scenario may also provide ``figures(results) -> dict[name, Figure]`` for
composite, thesis-style figures; otherwise each result's ``plot()`` is used.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..errors import ParameterError

RunFunction = Callable[..., dict[str, Any]]
FigureFunction = Callable[[dict[str, Any]], dict[str, Any]]


@dataclass(frozen=True)
class Scenario:
    """A named experiment.

    Attributes
    ----------
    name : str
        Name used by ``dmpc run NAME`` and :func:`run`.
    description : str
        One line shown by ``dmpc list``.
    run : callable
        ``run(**overrides) -> dict[str, result]``.
    figures : callable or None
        ``figures(results) -> dict[str, Figure]``; ``None`` means one
        ``result.plot()`` per result.
    reference : str
        What the scenario reproduces (thesis section and figures), or ``""``.
    """

    name: str
    description: str
    run: RunFunction
    figures: FigureFunction | None = None
    reference: str = ""


_REGISTRY: dict[str, Scenario] = {}


def register(
    name: str, description: str, *, figures: FigureFunction | None = None, reference: str = ""
) -> Callable[[RunFunction], RunFunction]:
    """Register the decorated function as scenario ``name``.

    Parameters
    ----------
    name : str
        Unique scenario name (kebab-case, e.g. ``"thesis-ch3-si"``).
    description : str
        One-line description.
    figures : callable, optional
        Builds composite figures from the results.
    reference : str, optional
        Thesis section / figures reproduced.

    Returns
    -------
    callable
        The decorator; it returns the function unchanged.
    """

    def decorator(fn: RunFunction) -> RunFunction:
        if name in _REGISTRY:
            raise ParameterError(f"scenario name {name!r} is already registered")
        _REGISTRY[name] = Scenario(name, description, fn, figures, reference)
        return fn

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
    """Run scenario ``name`` with keyword ``overrides`` and return its results."""
    return get(name).run(**overrides)
