"""Former home of the benchmark's team scenario, now :mod:`dmpc.bench.team` (re-exported here).

``dmpc.bench.fleet`` keeps working for one release, with a :class:`DeprecationWarning`: "fleet" names a team
run as separate processes (:mod:`dmpc.runtime`).  ``fleet_controller`` is now
:func:`~dmpc.bench.team.team_controller` and ``record_fleet`` :func:`~dmpc.bench.team.record_team` (whose
recordings are of kind ``"team"``).
"""

from __future__ import annotations

import warnings

from . import team as _team
from .team import NeighbourTopology, random_neighbours, record_team, team_controller

__all__ = ["NeighbourTopology", "fleet_controller", "random_neighbours", "record_fleet"]

warnings.warn("dmpc.bench.fleet moved to dmpc.bench.team (fleet_controller is team_controller, record_fleet is "
              "record_team); the old path will be removed in a later release", DeprecationWarning,
              stacklevel=2)  # fmt: skip

#: Former names of :func:`~dmpc.bench.team.team_controller` and :func:`~dmpc.bench.team.record_team`.
fleet_controller = team_controller
record_fleet = record_team


def __getattr__(name: str) -> object:
    return getattr(_team, name)
