"""Deprecated path of :mod:`dmpc.fixedtime.agents` (the fixed-time protocols as sampled-data agents).

``dmpc.controllers.fixedtime`` keeps working for one release, with a :class:`DeprecationWarning`; import
from :mod:`dmpc.fixedtime.agents` (or :mod:`dmpc.fixedtime`) instead.
"""

from __future__ import annotations

import warnings

from ..fixedtime import agents as _agents
from ..fixedtime.agents import *  # noqa: F403
from ..fixedtime.agents import __all__  # noqa: F401

warnings.warn("dmpc.controllers.fixedtime moved to dmpc.fixedtime.agents; the old path will be removed in a "
              "later release", DeprecationWarning, stacklevel=2)  # fmt: skip


def __getattr__(name: str) -> object:
    return getattr(_agents, name)
