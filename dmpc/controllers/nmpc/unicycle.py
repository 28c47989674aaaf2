"""Former home of the unicycle kinematics, now :mod:`dmpc.plants.kinematics` (re-exported here).

``dmpc.controllers.nmpc.unicycle`` keeps working for one release, with a :class:`DeprecationWarning`.
"""

from __future__ import annotations

import warnings

from ...plants import kinematics as _kinematics
from ...plants.kinematics import *  # noqa: F403
from ...plants.kinematics import __all__  # noqa: F401

warnings.warn("dmpc.controllers.nmpc.unicycle moved to dmpc.plants.kinematics; the old path will be removed in a "
              "later release", DeprecationWarning, stacklevel=2)  # fmt: skip


def __getattr__(name: str) -> object:
    return getattr(_kinematics, name)
