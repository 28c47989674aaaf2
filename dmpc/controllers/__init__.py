"""Controllers: the :class:`Controller` contract and every kind that implements it.

- :class:`~dmpc.controllers.mpc.CondensedMPC`: condensed linear MPC, incremental (Delta-u) or positional;
- :class:`~dmpc.controllers.nmpc.UnicycleNMPC`: CasADi/IPOPT NMPC of a unicycle (``nmpc`` extra);
- :mod:`~dmpc.fixedtime.agents`: the thesis's fixed-time protocols as sampled-data agents
  (``dmpc.controllers.fixedtime``, the former path, still imports with a deprecation warning).

:func:`build` rebuilds a controller from its :meth:`~Controller.describe` spec
(how the runtime's processes and fleet files get theirs).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ..errors import DMPCError, ParameterError
from .contract import AgentData, Controller, Decision, Inbox, Plan, StepInfo
from .mpc import CondensedMPC
from .nmpc import UnicycleNMPC
from .registry import BUILDERS as _BUILDERS
from .registry import register_builder

__all__ = [
    "AgentData",
    "CondensedMPC",
    "Controller",
    "Decision",
    "Inbox",
    "Plan",
    "StepInfo",
    "UnicycleNMPC",
    "build",
    "register_builder",
]


def build(spec: Mapping[str, Any]) -> Controller:
    """Rebuild a controller from a spec (the output of its ``describe()``).

    Parameters
    ----------
    spec : mapping
        ``{"type": "CondensedMPC" | "UnicycleNMPC" | ..., ...}``.

    Returns
    -------
    Controller

    Raises
    ------
    ParameterError
        Unknown ``type`` (the message lists the known ones) or an invalid spec.
    """
    if not isinstance(spec, Mapping) or "type" not in spec:
        raise ParameterError(f"a controller spec is a mapping with a 'type' key, got {spec!r}")
    _load_builtin()
    kind = spec["type"]
    if not isinstance(kind, str) or kind not in _BUILDERS:
        raise ParameterError(f"unknown controller type {kind!r}; known: {sorted(_BUILDERS)}")
    try:
        return _BUILDERS[kind](spec)
    except DMPCError:
        raise
    except (TypeError, ValueError, KeyError, IndexError, AttributeError, OverflowError) as exc:
        raise ParameterError(f"the {kind} spec is not valid ({type(exc).__name__}: {exc})") from exc


def _load_builtin() -> None:
    from ..fixedtime import agents  # noqa: F401  (register the built-in kinds)
    from . import builders  # noqa: F401
