"""The array engine: the per-agent loop's semantics, stepped for a whole team (or many runs of it) at once.

:func:`dmpc.simulate` runs a team on one of two engines (SPEC 8.2): the per-agent loop
(:class:`dmpc.scheduler.Scheduler`, the reference semantics and what every runtime process runs) or,
for in-process teams of :class:`~dmpc.controllers.mpc.CondensedMPC` agents, this engine, in which the
team owns its arrays and every stage of a step is one array operation over the team.  One job per
module:

- :mod:`.eligibility`: which engine runs a team (:func:`choose_engine`);
- :mod:`.graphs`: each distinct graph as links and one CSR matrix; the consensus sums of a step;
- :mod:`.links`: the channel's loss, delay, noise and the loop's filters as masks over the links;
- :mod:`.groups`: the QP vectors, solves, fallbacks and plans of the agents sharing a controller;
- :mod:`.plant`: the team's plant as matrix products;
- :mod:`.step`: the team's arrays and one step (:class:`TeamArrays`);
- :mod:`.record`: the preallocated record, cut per run into the loop's record;
- :mod:`.run`: the seam: validated teams in, the loop's record out (:func:`run_arrays`);
- :mod:`.batch`: many runs of one team as one batch (:func:`dmpc.studies.simulate_batch`).
"""

from __future__ import annotations

from .eligibility import ENGINES, choose_engine, ineligible, kept_per_agent
from .run import ArrayRun, run_arrays
from .step import TeamArrays

__all__ = ["ENGINES", "ArrayRun", "TeamArrays", "choose_engine", "ineligible", "kept_per_agent", "run_arrays"]
