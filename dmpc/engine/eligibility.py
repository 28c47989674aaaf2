"""Which engine runs a team: the array engine where it can and where its numbers are the per-agent ones.

Two lists decide :func:`choose_engine`:

- :func:`ineligible`: what the array engine cannot run at all (it then refuses ``engine="arrays"`` with a
  :class:`~dmpc.errors.ParameterError` naming every reason): controllers other than
  :class:`~dmpc.controllers.mpc.CondensedMPC`, agents of different state, input or output sizes or
  sampling periods, more than :data:`MAX_GROUPS` distinct controllers, hooks (they are called with each
  agent's decision objects), a team strategy other than ``strategy="batched"`` (a string: the array engine
  solves every group of agents in one call anyway), ``strategy="batched"`` without one shared controller
  (the Batched strategy's own contract) or beside a named ``solver=``;
- :func:`kept_per_agent`: why the automatic choice keeps the per-agent path for a team the array engine
  could run: a constrained team whose QPs go to an iterative solver (``solver="osqp"`` named, or
  ``solver_settings`` that configure the per-agent default backend).  The automatic choice runs the
  array engine only where both engines compute the exact optimum of the same QPs (the explicit gain of
  an unconstrained controller, the compiled kernel, DAQP), so a run gives the per-agent path's numbers to
  rounding.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from ..controllers.mpc import CondensedMPC
from ..errors import ParameterError

__all__ = ["ENGINES", "EXACT_SOLVERS", "MAX_GROUPS", "choose_engine", "ineligible", "kept_per_agent"]

#: The engines of :func:`dmpc.simulate`: the per-agent loop (the reference semantics, what the runtime's
#: processes run) and the array engine.
ENGINES = ("agents", "arrays")
#: Distinct controllers (groups of agents sharing one) the array engine batches at most.
MAX_GROUPS = 16
#: Solvers named (or ``None``: the compiled kernel) whose answers are the exact optimum in both engines
#: (``"batched"``: :class:`solvers.BatchedQP`, the compiled kernel).
EXACT_SOLVERS = (None, "batched", "daqp")


def _spelled(strategy: object, solver: str | None) -> tuple[object, str | None]:
    """Read the deprecated ``solver="batched"`` as ``strategy="batched"`` with no solver named."""
    if solver == "batched" and strategy is None:
        return "batched", None
    return strategy, solver


def _is_batched(strategy: object) -> bool:
    return isinstance(strategy, str) and strategy == "batched"


def ineligible(team: Any, *, strategy: object = None, hooks: Sequence[Any] = (), solver: str | None = None
               ) -> list[str]:  # fmt: skip
    """Return why the array engine cannot run ``team`` (empty when it can).

    Parameters
    ----------
    team : Team
        The validated team (:func:`dmpc.scheduler.build_team`).
    strategy : object, optional
        A team strategy given to :func:`dmpc.simulate` (``"batched"``, the string, is the array engine's own).
    hooks : sequence
        Hooks given to :func:`dmpc.simulate`.
    solver : str, optional
        The solver name given to :func:`dmpc.simulate`.
    """
    from .step import controller_groups

    strategy, solver = _spelled(strategy, solver)
    out = []
    ctrls = [a.controller for a in team.agents]
    other = [(i, c) for i, c in enumerate(ctrls) if not isinstance(c, CondensedMPC)]
    if other:
        i, c = other[0]
        out.append(f"agent {i} has a {type(c).__name__} (the array engine steps teams of CondensedMPC agents)")
    else:
        for what in ("n", "m", "p", "T"):
            values = sorted({getattr(c, what) for c in ctrls})
            if len(values) > 1:
                out.append(f"the controllers differ in {what} ({values}); the array engine needs one {what}")
        groups = controller_groups(ctrls)
        if len(groups) > MAX_GROUPS:
            out.append(f"the agents use {len(groups)} different controllers (the array engine batches at most "
                       f"{MAX_GROUPS} groups of agents sharing one)")  # fmt: skip
        if _is_batched(strategy) and len({id(c) for c in ctrls}) > 1:
            out.append("strategy='batched' needs one CondensedMPC shared by all agents")
    if len({a.period for a in team.agents}) > 1:
        out.append("the agents sample at different periods")
    if hooks:
        out.append("hooks= are called with every agent's decision objects (the per-agent path)")
    if _is_batched(strategy):
        if solver is not None:
            out.append(f"strategy='batched' beside solver={solver!r} (the per-agent loop's Batched strategy)")
    elif strategy is not None:
        out.append(f"a team strategy was given (strategy={strategy!r})")
    if team.collision is not None:
        out.append("some controller avoids collisions")
    return out


def kept_per_agent(team: Any, *, solver: str | None = None, solver_settings: Mapping[str, Any] | None = None,
                   strategy: object = None) -> list[str]:  # fmt: skip
    """Return why the automatic choice keeps an eligible team on the per-agent path (empty: it does not)."""
    strategy, solver = _spelled(strategy, solver)
    ctrls = [a.controller for a in team.agents]
    if not any(getattr(c, "constrained", True) for c in ctrls):
        return []  # unconstrained: the exact gain in both engines, whatever the solver name
    if _is_batched(strategy):
        return []  # the compiled kernel in both engines (the solver_settings are its own)
    if solver is None and solver_settings:
        return ["solver_settings without solver= configure the per-agent default backend (OSQP)"]
    if solver is None and any(getattr(c, "solver_settings", None) for c in ctrls):
        return ["the controller's solver_settings configure the per-agent default backend (OSQP)"]
    if solver not in EXACT_SOLVERS:
        return [f"solver={solver!r} is iterative: its numbers are the per-agent path's (engine='arrays' runs it "
                "per agent on arrays)"]  # fmt: skip
    return []


def choose_engine(engine: str | None, team: Any, *, strategy: object = None, hooks: Sequence[Any] = (),
                  solver: str | None = None, solver_settings: Mapping[str, Any] | None = None) -> str:  # fmt: skip
    """Return ``"arrays"`` or ``"agents"`` for ``engine`` (``None`` or ``"auto"``: the automatic choice).

    Raises
    ------
    ParameterError
        ``engine`` is not one of ``None``, ``"auto"``, ``"agents"``, ``"arrays"``, or ``engine="arrays"``
        for a team the array engine cannot run (the message names every reason).
    """
    if engine not in (None, "auto", *ENGINES):
        raise ParameterError(f"engine must be 'agents', 'arrays' or None (the automatic choice), got {engine!r}")
    if engine == "agents":
        return "agents"
    reasons = ineligible(team, strategy=strategy, hooks=hooks, solver=solver)
    if engine == "arrays":
        if reasons:
            raise ParameterError("engine='arrays' cannot run this team: " + "; ".join(reasons))
        return "arrays"
    if reasons or kept_per_agent(team, solver=solver, solver_settings=solver_settings, strategy=strategy):
        return "agents"
    return "arrays"
