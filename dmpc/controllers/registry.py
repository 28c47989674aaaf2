"""The table of controller kinds :func:`dmpc.controllers.build` rebuilds, and how a kind registers.

A kind's module registers its builder with :func:`register_builder` when it is imported;
:func:`dmpc.controllers.build` imports the built-in kinds' modules before it looks a kind up. This module
imports nothing of the project, so that the kinds' modules (under :mod:`dmpc.controllers` and
:mod:`dmpc.fixedtime`) can register without importing the package that builds them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["BUILDERS", "register_builder"]

#: ``describe()["type"]`` -> the function that rebuilds the controller from that spec.
BUILDERS: dict[str, Callable[[Mapping[str, Any]], Any]] = {}


def register_builder(type_name: str) -> Callable[[Callable[[Mapping[str, Any]], Any]], Any]:
    """Return a decorator: ``build({"type": type_name, ...})`` calls the decorated function."""

    def decorator(fn: Callable[[Mapping[str, Any]], Any]) -> Callable[[Mapping[str, Any]], Any]:
        BUILDERS[type_name] = fn
        return fn

    return decorator
