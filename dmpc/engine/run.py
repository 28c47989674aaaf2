"""The seam between :func:`dmpc.simulate` and the array engine: run validated teams, return the loop's record.

:func:`run_arrays` takes the teams :func:`dmpc.scheduler.build_team` validated (one per run: one for
:func:`dmpc.simulate`, ``R`` for :func:`dmpc.studies.simulate_batch`) and returns, per run, what the
per-agent loop leaves behind: the recorded arrays (:meth:`dmpc.record.StepLog.arrays`' dict, the input of
:func:`dmpc.scheduler.team_result`), the agents excluded by the non-finite policy, and the descriptions
of how the run went (the result's ``meta["strategy"]`` and ``meta["transport"]``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from tqdm.auto import tqdm

from ..errors import BudgetExceeded
from ..options import TeamOptions
from ..transports.inprocess import Channel, check_channel
from .step import TeamArrays

__all__ = ["ArrayRun", "run_arrays"]


@dataclass
class ArrayRun:
    """One run's outcome, as the per-agent loop's :class:`~dmpc.scheduler.Scheduler` leaves it.

    Attributes
    ----------
    arrays : dict
        The record (:meth:`dmpc.record.StepLog.arrays`).
    excluded : dict of int to (int, str)
        Agents taken out of the team: ``{agent: (step, what was not finite)}``.
    strategy : dict
        How the decisions were computed (``meta["strategy"]``).
    transport : dict
        The in-process bus and its channel (``meta["transport"]``).
    """

    arrays: dict[str, Any]
    excluded: dict[int, tuple[int, str]]
    strategy: dict[str, Any]
    transport: dict[str, Any]


def run_arrays(
    teams: Sequence[Any],
    channels: Sequence[Channel | None],
    steps: int,
    options: TeamOptions | None = None,
    *,
    strategy: str | None = None,
    shared_leader: bool = False,
    progress: bool | None = None,
    label: str = "",
    max_wall_s: float | None = None,
) -> list[ArrayRun]:
    """Run ``steps`` steps of every team on the array engine (the teams share controllers and topology).

    Parameters
    ----------
    teams : sequence of Team
        One validated team per run.
    channels : sequence of Channel or None
        One per run.
    steps : int
    options : TeamOptions, optional
        The options the teams were built with, as given to :func:`dmpc.simulate`: its ``solver`` and
        ``solver_settings`` choose the solves (no solver: the compiled kernel).
    strategy : {None, "batched"}
        ``"batched"``: the ``solver_settings`` are those of the compiled kernel (:class:`solvers.BatchedQP`),
        as ``strategy="batched"`` of :func:`dmpc.simulate` makes them.
    shared_leader : bool
        Every run follows the same leader signal.
    progress : bool, optional
        Progress bar (default: on a terminal).
    label : str
        The progress bar's label.
    max_wall_s : float, optional
        Wall-clock budget, checked after every step.

    Returns
    -------
    list of ArrayRun
        One per team, in order.

    Raises
    ------
    BudgetExceeded
        The run took longer than ``max_wall_s``.
    """
    channels = [check_channel(ch) for ch in channels]  # as the per-agent loop's bus checks its channel
    opts = TeamOptions() if options is None else options
    engine = TeamArrays(teams, channels, steps, solver=opts.solver, solver_settings=opts.solver_settings,
                        strategy=strategy, shared_leader=shared_leader)  # fmt: skip
    start = time.perf_counter()
    for k in tqdm(range(steps), desc=label or "simulate", disable=None if progress is None else not progress,
                  leave=False):  # fmt: skip
        engine.step(k)
        if max_wall_s is not None and (elapsed := time.perf_counter() - start) > max_wall_s:
            raise BudgetExceeded(f"the run exceeded max_wall_s = {max_wall_s:g} s: {elapsed:.3g} s after "
                                 f"step {k + 1} of {steps}")  # fmt: skip
    description = engine.describe()
    return [ArrayRun(engine.record.arrays(r), dict(engine.excluded_at[r]), description, bus.describe())
            for r, bus in enumerate(engine.links.buses)]  # fmt: skip
