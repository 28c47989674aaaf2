"""Former home of the team benchmark, now :mod:`solvers.bench.team` (re-exported here).

``solvers.bench.fleet`` keeps working for one release, with a :class:`DeprecationWarning`; ``fleet_benchmark``
is now :func:`~solvers.bench.team.team_benchmark` (the same function).
"""

from __future__ import annotations

import warnings

from . import team as _team
from .team import peak_memory_batched, run_batched, team_benchmark

__all__ = ["fleet_benchmark", "peak_memory_batched", "run_batched"]

warnings.warn("solvers.bench.fleet moved to solvers.bench.team (fleet_benchmark is team_benchmark); the old path "
              "will be removed in a later release", DeprecationWarning, stacklevel=2)  # fmt: skip

#: The former name of :func:`~solvers.bench.team.team_benchmark`.
fleet_benchmark = team_benchmark


def __getattr__(name: str) -> object:
    return getattr(_team, name)
