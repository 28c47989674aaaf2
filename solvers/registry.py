"""Backends registered by name, behind guarded imports.

Each backend module registers a factory with :func:`register`; the factory
is only called (and the optional package only imported) when the backend is
requested, so missing optional solvers never break ``import solvers``.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .base import QPBackend
from .errors import SolverNotFound


@dataclass(frozen=True)
class BackendInfo:
    """Registry entry of one backend.

    Attributes
    ----------
    name : str
        Name passed to :func:`make`.
    factory : callable
        ``factory(**settings) -> QPBackend``.
    requires : tuple of str
        Importable modules the backend needs.
    extra : str
        The ``pip install 'dmpc[EXTRA]'`` extra that brings them.
    description : str
        One line for listings and reports.
    """

    name: str
    factory: Callable[..., QPBackend]
    requires: tuple[str, ...] = ()
    extra: str = ""
    description: str = ""

    def installed(self) -> bool:
        """Whether every module in :attr:`requires` can be imported (a module found once stays found)."""
        for mod in self.requires:
            if mod not in _FOUND:
                if importlib.util.find_spec(mod) is None:
                    return False
                _FOUND.add(mod)
        return True


#: Modules :meth:`BackendInfo.installed` has found (every agent's workspace asks again; a search costs ~0.5 ms).
_FOUND: set[str] = set()


_BACKENDS: dict[str, BackendInfo] = {}
_RESOLVERS: list[Callable[[str], BackendInfo | None]] = []


def register(info: BackendInfo) -> None:
    """Register a backend (replacing one of the same name)."""
    _BACKENDS[info.name] = info


def register_resolver(resolver: Callable[[str], BackendInfo | None]) -> None:
    """Register a function resolving dynamic names such as ``"qpsolvers:quadprog"``."""
    _RESOLVERS.append(resolver)


def lookup(name: str) -> BackendInfo:
    """Return the registry entry for ``name``.

    Raises
    ------
    SolverNotFound
        If ``name`` is unknown, or known but its package is missing (the
        message names the extra to install).
    """
    info = _BACKENDS.get(name)
    if info is None:
        for resolver in _RESOLVERS:
            info = resolver(name)
            if info is not None:
                break
    if info is None:
        raise SolverNotFound(f"unknown solver {name!r}; available: {', '.join(available())}")
    if not info.installed():
        hint = f"pip install 'dmpc[{info.extra}]'" if info.extra else f"pip install {' '.join(info.requires)}"
        raise SolverNotFound(f"solver {name!r} needs {', '.join(info.requires)}, which is not installed: {hint}")
    return info


def make(name: str, **settings: Any) -> QPBackend:
    """Create a fresh workspace of backend ``name`` with ``settings``."""
    return lookup(name).factory(**settings)


def available() -> list[str]:
    """Return the names of the registered backends whose packages are installed."""
    return sorted(name for name, info in _BACKENDS.items() if info.installed())


def registered() -> dict[str, BackendInfo]:
    """Return every registered entry, installed or not."""
    return dict(_BACKENDS)
