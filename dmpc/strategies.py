"""Team strategies: how the decisions of the agents acting at one step are computed.

The loop hands the strategy the acting agents and their inboxes and gets one
:class:`~dmpc.controllers.contract.Decision` per agent.  :class:`PerAgent` (the default) lets
every agent solve its own problem with its own workspace, which is what each
process of the runtime does.  :class:`Batched` solves the problems of many agents
sharing one :class:`~dmpc.controllers.mpc.CondensedMPC` in one
:class:`solvers.BatchedQP` call, or of many unicycles sharing one RTI
:class:`~dmpc.controllers.nmpc.UnicycleNMPC` in one team RTI step
(:mod:`dmpc.controllers.nmpc.team_rti`): the same decisions, computed as array
operations over the agents.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .agent import Agent
from .controllers.contract import NONFINITE_STATUS, Decision, Inbox, StepInfo, settle
from .controllers.mpc.workspace import usable_qp_vectors
from .errors import ParameterError, ParameterTypeError, SolverSettingsError

__all__ = ["Batched", "ExchangeRounds", "PerAgent", "TeamStrategy", "make_strategy"]


@runtime_checkable
class TeamStrategy(Protocol):
    """Computes the decisions of the agents acting at one step."""

    def bind(self, agents: Sequence[Agent]) -> None:
        """Check, once before the first step, that the strategy can serve these agents (raise otherwise)."""
        ...

    def decide(self, agents: Sequence[Agent], inboxes: Sequence[Inbox]) -> list[Decision]:
        """Return one decision per agent, in order."""
        ...

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        ...


class PerAgent:
    """Every agent decides with its own controller and workspace (the decentralised default)."""

    def bind(self, agents: Sequence[Agent]) -> None:
        """Nothing to check."""

    def decide(self, agents: Sequence[Agent], inboxes: Sequence[Inbox]) -> list[Decision]:
        """``[agent.decide(inbox) for each agent]``."""
        return [agent.decide(inbox) for agent, inbox in zip(agents, inboxes)]

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"type": "PerAgent"}


class Batched:
    """Agents sharing one controller solve their problems in one batched call.

    Two kinds of team are served:

    * one shared :class:`~dmpc.controllers.mpc.CondensedMPC`: the per-step
      vectors ``q``, ``l``, ``u`` of the whole team are built as array
      operations (:meth:`~dmpc.controllers.mpc.CondensedMPC.batch_vectors`)
      and solved by :class:`solvers.BatchedQP` (exact, infeasible members
      flagged individually);
    * one shared :class:`~dmpc.controllers.nmpc.UnicycleNMPC` with
      ``method="rti"`` (no avoidance constraints): the team RTI step of
      :class:`~dmpc.controllers.nmpc.team_rti.TeamRTI` (all linearisations in one
      CasADi call, the condensed QPs built over the agent axis and solved in
      one call of the batched kernel), the per-agent RTI decisions up to rounding.

    A controller may also provide its own team step: a method
    ``batch_decider()`` returning an object with ``decide(agents, inboxes) ->
    list[Decision]`` (and optionally ``describe()``).  In every case an agent
    whose member failed applies its own fallback.

    ``strategy="batched"`` of :func:`dmpc.simulate` is this strategy, with the run's ``solver_settings``
    as its settings (``solver="batched"`` is the deprecated spelling).

    Parameters
    ----------
    **settings
        Keyword settings of :class:`solvers.BatchedQP` (``max_rounds``, ``primal_tol``,
        ``daqp_settings``...), checked here; a team step of another kind refuses them.
    """

    def __init__(self, **settings: Any) -> None:
        from solvers.batched import check_batched_settings
        from solvers.errors import SettingsError

        try:
            self.settings = check_batched_settings(settings)
        except SettingsError as exc:
            raise SolverSettingsError(str(exc)) from exc
        except (TypeError, ValueError, OverflowError) as exc:  # a value the schema could not even compare
            raise ParameterTypeError(f"solver_settings of strategy='batched': {exc}") from exc
        self._qp: Any = None
        self._mpc: Any = None
        self._team_step: Any = None

    def bind(self, agents: Sequence[Agent]) -> None:
        """Require one shared controller with a team step; set it up once."""
        from solvers import BatchedQP

        from .controllers.mpc import CondensedMPC

        self._team_step = self._mpc = self._qp = None
        ctrls = {id(a.controller) for a in agents}
        ctrl = agents[0].controller if agents else None
        shared = len(ctrls) == 1
        if shared and ctrl is not None and not isinstance(ctrl, CondensedMPC):
            step = self._controller_step(ctrl)
            if step is not None:
                if self.settings:
                    raise ParameterError(f"strategy='batched' with a {type(ctrl).__name__} takes no BatchedQP settings "
                                         f"(solver_settings), got {sorted(self.settings)}")  # fmt: skip
                self._team_step = step
                return
        if not shared or not isinstance(ctrl, CondensedMPC):
            raise ParameterError("strategy='batched' (the Batched strategy) needs one CondensedMPC shared by all "
                                 "agents, or one shared UnicycleNMPC with method='rti' "
                                 "(no collision_radius)")  # fmt: skip
        self._mpc = ctrl
        self._qp = BatchedQP(ctrl.P, ctrl.C, **self.settings)

    def decide(self, agents: Sequence[Agent], inboxes: Sequence[Inbox]) -> list[Decision]:
        """Solve every acting agent's problem in one call."""
        if self._team_step is not None:
            return list(self._team_step.decide(agents, inboxes))
        mpc = self._mpc
        refs = [mpc.reference(a, inbox) for a, inbox in zip(agents, inboxes)]
        n_agents = len(agents)
        q = np.empty((n_agents, mpc.nz))
        lo = np.empty((n_agents, mpc.nc))
        hi = np.empty((n_agents, mpc.nc))
        X = np.array([a.x for a in agents])
        U = np.array([a.u_prev for a in agents])
        D = np.array([a.workspace.disturbance_estimate for a in agents])
        for ndim in (1, 2):  # constant references and per-step (trajectory) references
            rows = [i for i, r in enumerate(refs) if r.ndim == ndim]
            if rows:
                R = np.array([refs[i] for i in rows])
                q[rows], lo[rows], hi[rows] = mpc.batch_vectors(X[rows], U[rows], R, D[rows])
        rows = np.flatnonzero(usable_qp_vectors(q, lo, hi))
        sol = self._qp.solve(q[rows], lo[rows], hi[rows]) if rows.size else None
        per_agent_time = float(getattr(sol, "solve_time", 0.0)) / max(n_agents, 1)
        iterations = np.asarray(getattr(sol, "iterations", np.zeros(rows.size)), dtype=int).reshape(-1)
        row_of = {int(i): r for r, i in enumerate(rows)}
        out = []
        for i, agent in enumerate(agents):
            r = row_of.get(i)
            if r is None:  # its vectors overflowed: not in the batch, the loop applies its non-finite policy
                out.append(settle(mpc, agent, refs[i], None, StepInfo(NONFINITE_STATUS, False)))
                continue
            z = sol.z[r]
            ok = bool(sol.found[r]) and bool(np.all(np.isfinite(z)))
            its = int(iterations[r]) if iterations.size == rows.size else 0
            plan = mpc.plan_from(agent.x, agent.u_prev, z[: mpc.n_w].reshape(mpc.Hu, mpc.m)) if ok else None
            info = StepInfo(str(sol.status[r]), ok, per_agent_time, its)
            out.append(settle(mpc, agent, refs[i], plan, info))
        return out

    @property
    def team_step(self) -> Any:
        """The controller's team step in use (e.g. :class:`~dmpc.controllers.nmpc.team_rti.TeamRTI`), or ``None``."""
        return self._team_step

    @property
    def fleet(self) -> Any:
        """Deprecated spelling of :attr:`team_step` (kept for one release, with a :class:`DeprecationWarning`)."""
        warnings.warn("Batched.fleet is now Batched.team_step; the old name will be removed in a later release",
                      DeprecationWarning, stacklevel=2)  # fmt: skip
        return self._team_step

    @staticmethod
    def _controller_step(ctrl: Any) -> Any:
        """Return the team step of a shared controller (its ``batch_decider()``), or ``None``."""
        hook = getattr(ctrl, "batch_decider", None)
        return hook() if callable(hook) else None

    def describe(self) -> dict[str, Any]:
        """JSON-able description (what ran: the batched QP solver, or the controller's team step).

        The controller's team step is described under ``"team_step"`` (results saved before this name, with
        the key ``"fleet"``, load with both keys: :func:`dmpc.results.load`).
        """
        step = self._team_step
        if step is not None:
            describe = getattr(step, "describe", None)
            desc = describe() if callable(describe) else {"type": type(step).__name__}
            return {"type": "Batched", "solver": type(step).__module__ + "." + type(step).__name__,
                    "team_step": desc, "settings": {}}  # fmt: skip
        out = {"type": "Batched", "solver": "solvers.BatchedQP", "settings": dict(self.settings)}
        if self._qp is not None:
            out["backend"] = self._qp.backend  # "kernel" (compiled, solvers.kernel) or "numpy"
        return out


class ExchangeRounds:
    """Agents exchange provisional values ``rounds`` times within one step, then decide.

    Round 1 is the ordinary step (each agent's reference from the messages of
    step ``k``).  In each further round every acting agent computes the value
    it would broadcast (:meth:`exchange_value` of its controller, e.g. a
    fixed-time observer's corrected estimate), and its neighbours rebuild their
    references with those values in place of the ones in their inbox: a
    Jacobi sweep per round, as an implicit distributed observer needs.  The
    rounds run in-process (the runtime exchanges one message per step and
    refuses this strategy); agents whose controller has no ``exchange_value``
    are refused.

    Parameters
    ----------
    rounds : int
        Exchange rounds per step (``>= 1``; 1 is :class:`PerAgent`).
    """

    def __init__(self, rounds: int):
        from .validation import positive_int

        self.rounds = positive_int("rounds", rounds)

    def bind(self, agents: Sequence[Agent]) -> None:
        """Require every controller to provide ``exchange_value``."""
        bad = sorted({type(a.controller).__name__ for a in agents if not hasattr(a.controller, "exchange_value")})
        if bad:
            raise ParameterError(f"ExchangeRounds needs controllers with exchange_value(); {bad} have none")

    def decide(self, agents: Sequence[Agent], inboxes: Sequence[Inbox]) -> list[Decision]:
        """Sweep ``rounds - 1`` times over the provisional values, then decide."""
        inboxes = list(inboxes)
        refs = [a.controller.reference(a, inbox) for a, inbox in zip(agents, inboxes)]
        for _ in range(self.rounds - 1):
            values = {a.id: a.controller.exchange_value(a, ref) for a, ref in zip(agents, refs)}
            inboxes = [_with_values(inbox, values) for inbox in inboxes]
            refs = [a.controller.reference(a, inbox) for a, inbox in zip(agents, inboxes)]
        return [settle(a.controller, a, ref, *a.controller.decide(a, ref)) for a, ref in zip(agents, refs)]

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"type": "ExchangeRounds", "rounds": self.rounds}


def _with_values(inbox: Inbox, values: dict[int, dict[str, np.ndarray]]) -> Inbox:
    """Return the inbox with the neighbours' message extras replaced by their provisional values."""
    from dataclasses import replace

    neighbors = {}
    for j, (w, msg) in inbox.neighbors.items():
        if j in values:
            extras = {**msg.extras, **{k: tuple(float(v) for v in np.ravel(x)) for k, x in values[j].items()}}
            msg = replace(msg, extras=extras)
        neighbors[j] = (w, msg)
    return replace(inbox, neighbors=neighbors)


def make_strategy(strategy: TeamStrategy | str | None) -> TeamStrategy:
    """Return the strategy for ``strategy`` (an object, ``"per-agent"``, ``"batched"`` or ``None`` = per agent)."""
    if strategy is None or (isinstance(strategy, str) and strategy == "per-agent"):
        return PerAgent()
    if isinstance(strategy, str) and strategy == "batched":
        return Batched()
    if isinstance(strategy, str) or not callable(getattr(strategy, "decide", None)):
        raise ParameterError(f"strategy must be 'per-agent', 'batched' or a TeamStrategy, got {strategy!r}")
    return strategy
