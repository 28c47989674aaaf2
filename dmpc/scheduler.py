"""The one synchronous team loop (SPEC section 4), for every agent kind: where its parts live.

One job per module:

- :mod:`dmpc.team`: a team, validated and built once (:class:`Team`, :func:`build_team`);
- :mod:`dmpc.loop`: the loop, one step after the other (:class:`Scheduler`);
- :mod:`dmpc.record`: the per-step record and the result it becomes (:class:`StepLog`,
  :func:`team_result`, :func:`run_meta`);
- :mod:`dmpc.runs`: the entry point (:func:`simulate`), and the preparation and finishing of a run;
- :mod:`dmpc.options`: the options of a team run (:class:`~dmpc.options.TeamOptions`).

This module re-exports their public names, so ``from dmpc.scheduler import Scheduler, build_team``
works as it always has.
"""

from __future__ import annotations

from .loop import Hook, Scheduler
from .options import TeamOptions
from .record import StepLog, run_meta, team_result
from .renamed import renamed
from .runs import PreparedRun, finish_run, prepare_run, run_prepared, simulate, warn_fallbacks
from .team import LeaderSpec, Team, build_team, initial_states

__all__ = [
    "Hook",
    "LeaderSpec",
    "PreparedRun",
    "Scheduler",
    "StepLog",
    "Team",
    "TeamOptions",
    "build_team",
    "finish_run",
    "initial_states",
    "prepare_run",
    "run_meta",
    "run_prepared",
    "simulate",
    "team_result",
    "warn_fallbacks",
]

__getattr__ = renamed(__name__, {"Recorder": ("dmpc.record.StepLog", StepLog)})
