"""Former home of the team RTI step, now :mod:`dmpc.controllers.nmpc.team_rti` (re-exported here).

``dmpc.controllers.nmpc.fleet`` and its names ``FleetRTI`` (now :class:`~dmpc.controllers.nmpc.team_rti.TeamRTI`)
and ``FleetStep`` (now :class:`~dmpc.controllers.nmpc.team_rti.TeamRTIStep`) keep working for one release,
with a :class:`DeprecationWarning`: in dmpc, "fleet" names the team run as separate processes
(:mod:`dmpc.runtime`) alone.
"""

from __future__ import annotations

import warnings

from . import team_rti as _team_rti
from .team_rti import *  # noqa: F403
from .team_rti import __all__ as _new_names

#: Old name -> new name.
RENAMED = {"FleetRTI": "TeamRTI", "FleetStep": "TeamRTIStep"}

__all__ = [*_new_names, *RENAMED]

warnings.warn("dmpc.controllers.nmpc.fleet moved to dmpc.controllers.nmpc.team_rti (FleetRTI is now TeamRTI); the "
              "old path will be removed in a later release", DeprecationWarning, stacklevel=2)  # fmt: skip


def __getattr__(name: str) -> object:
    new = RENAMED.get(name)
    if new is not None:
        warnings.warn(f"dmpc.controllers.nmpc.fleet.{name} is now dmpc.controllers.nmpc.team_rti.{new}; the old "
                      "name will be removed in a later release", DeprecationWarning, stacklevel=2)  # fmt: skip
        return getattr(_team_rti, new)
    return getattr(_team_rti, name)
