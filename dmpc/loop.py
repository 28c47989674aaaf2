"""The one synchronous team loop (SPEC section 4), for every agent kind.

Each step ``k`` the scheduler selects the active graph; every agent that acts
at ``k`` receives, through the transport, the newest message of each of its
in-neighbours (states sampled at ``k`` on ideal links: a Jacobi update, no
agent sees another's ``k+1`` state) and, when pinned, the leader's; it builds
its reference, decides (its fallback when the solve fails); the plant moves
every agent over the step; each agent commits and broadcasts its new state.
The scheduler owns the clock, the graph, the message exchange and the record;
agents own their state, controller, plan and solver workspace.

:func:`dmpc.simulate` (:mod:`dmpc.runs`) runs a whole team in this process over the in-process bus.
The runtime (:mod:`dmpc.runtime`) runs the same :class:`Scheduler`, one agent
per process, over Zenoh: runtime equals simulate by construction.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from .agent import Agent, StepRecord
from .controllers.contract import NONFINITE_STATUS, Controller, Decision, Inbox
from .errors import (
    BudgetExceeded,
    DimensionError,
    NonFiniteError,
    ParameterTypeError,
)
from .frozen import maker
from .messages import LEADER, StateMessage, decide_in_range, numbers_in_range
from .plants.base import Plant, check_states
from .record import StepLog
from .strategies import TeamStrategy, make_strategy
from .team import Team
from .validation import MAX_MAGNITUDE, in_range, numbers

__all__ = ["Hook", "Scheduler", "check_hooks"]

_make_inbox = maker(Inbox)

#: What an agent's inbox reads of one graph: ``(in-neighbours, weights, sources, avoided, pinned)``.
_Sources = tuple[tuple[int, ...], tuple[float, ...], Sequence[int], "list[int] | None", bool]

#: A hook is called after every decision: ``hook(step, agent, decision)``.
Hook = Callable[[int, Agent, Decision], None]


def check_hooks(hooks: object) -> list[Hook]:
    """Validate ``hooks``: a sequence of callables ``hook(step, agent, decision)``."""
    if callable(hooks) or isinstance(hooks, (str, bytes)) or not isinstance(hooks, Sequence):
        raise ParameterTypeError(f"hooks must be a sequence of callables hook(step, agent, decision), got {hooks!r}")
    bad = [i for i, h in enumerate(hooks) if not callable(h)]
    if bad:
        raise ParameterTypeError(f"hooks[{bad[0]}] is not callable: {hooks[bad[0]]!r}")
    return list(hooks)


class Scheduler:
    """Runs a team's steps for the agents local to this process.

    Parameters
    ----------
    team : Team
        The team (all its agents; only ``local`` ones are stepped here).
    transport : Transport
        How messages travel (the in-process bus, or Zenoh in the runtime).
    local : sequence of int, optional
        Agents run by this scheduler (all by default; one per runtime process).
    strategy : TeamStrategy, optional
        How decisions are computed (:class:`~dmpc.strategies.PerAgent` by default).
    hooks : sequence of callable
        Called after every decision as ``hook(step, agent, decision)`` (e.g. a QP recorder).
    publish_leader : bool
        Publish the leader's messages from here (the simulator; in the runtime a leader process does).
    plant : Plant, optional
        Overrides ``team.plant`` (the runtime advances its one agent with the agent's own plant).

    Notes
    -----
    What each agent's inbox collects of each graph is made here, once per distinct graph, from the team as it
    is now (its topology, collision graph, leader, and each agent's pinning weight and controller): a team's
    are fixed for its run.
    """

    def __init__(
        self,
        team: Team,
        transport: Any,
        local: Sequence[int] | None = None,
        strategy: TeamStrategy | None = None,
        hooks: Sequence[Hook] = (),
        publish_leader: bool = True,
        plant: Plant | None = None,
    ):
        self.team = team
        self.transport = transport
        self.local = list(range(team.N)) if local is None else [int(i) for i in local]
        self.agents = [team.agents[i] for i in self.local]
        self.strategy = make_strategy(strategy)
        self.strategy.bind(self.agents)
        self.hooks = list(hooks)
        self.publish_leader = publish_leader and team.leader is not None
        self.plant = plant or team.plant
        self._avoid = None
        if team.collision is not None:
            self._avoid = [[int(j) for j in np.flatnonzero(team.collision[i] > 0) if j != i] for i in range(team.N)]
        # Per graph and agent: its in-neighbours and their weights as Python tuples, what its inbox collects and
        # avoids, and whether it hears the leader; made once per distinct graph (the agents' pinning weights and
        # controllers as they are now: a team's, fixed for its run).
        topo, lists = team.topology, {}
        self._neighbors: list[list[_Sources]] = []
        for g in range(topo.n_graphs):
            nb = topo.neighbors(g)
            if id(nb) not in lists:
                lists[id(nb)] = [self._sources(agent, tuple(idx.tolist()), tuple(w.tolist()))
                                 for agent, (idx, w) in zip(team.agents, nb)]  # fmt: skip
            self._neighbors.append(lists[id(nb)])
        self.record = StepLog(team, self.local)
        self._sizes = [a.controller.n for a in self.agents]
        self._every_step = all(a.period == 1 for a in self.agents)  # every local agent decides at every step
        self._everyone = [True] * len(self.agents)  # who is in the team, when nobody is out
        self._outputs_differ = not all(getattr(a.controller, "output_is_state", False) for a in self.agents)
        # One controller shared by the local agents whose output of stacked states is, row for row, its output of
        # each (``output_by_rows``): the range test computes the team's next outputs in one call
        shared = {id(a.controller): a.controller for a in self.agents}
        only = next(iter(shared.values())) if len(shared) == 1 else None
        self._row_outputs = only if self._outputs_differ and getattr(only, "output_by_rows", False) else None
        # The transport's statistics of the local agents each step, or the empty ones of a transport that keeps none
        self._asks_stats = bool(getattr(transport, "records_stats", True))
        self._no_stats: list[dict[str, Any]] = [{} for _ in self.agents]
        #: Agents taken out of the team by the non-finite policy: id -> (step, what was not finite).
        self.excluded: dict[int, tuple[int, str]] = {}
        self._refused: dict[int, int] = {}

    # ------------------------------------------------------------------ step pieces
    def start(self) -> None:
        """Publish the local agents' states of step 0 (and the leader's)."""
        if self.publish_leader:
            self._publish_leader(0)
        self._broadcast([agent.message(0, 0.0) for agent in self.agents if self.in_team(agent, 0)])

    def _sources(self, agent: Agent, nbrs: tuple[int, ...], weights: tuple[float, ...]) -> _Sources:
        """Return what ``agent``'s inbox reads for the in-neighbours ``nbrs`` (with their ``weights``).

        ``(nbrs, weights, sources, avoid, pinned)``: the sources to collect (the in-neighbours, the robots it
        avoids, the leader when it is pinned), the robots it avoids (``None`` unless its controller avoids
        collisions) and whether it hears the leader.
        """
        pinned = agent.pinning > 0.0 and self.team.leader is not None
        avoids = getattr(agent.controller, "avoids_collisions", False)
        avoid = self._avoid[agent.id] if self._avoid is not None and avoids else None
        sources: Sequence[int] = (*nbrs, LEADER) if pinned else nbrs
        if avoids:
            if avoid is not None:
                sources = sorted(set(nbrs) | set(avoid))
            else:  # collision_graph="communication": avoid the in-neighbours
                sources = avoid = list(nbrs)
            if pinned:  # a list of its own (with "communication", the one avoid is too)
                sources.append(LEADER)
        return nbrs, weights, sources, avoid, pinned

    def inbox(self, agent: Agent, g: int, k: int, t: float) -> Inbox:
        """Collect agent's messages of step ``k`` through the transport (graph ``g`` active)."""
        team = self.team
        i = agent.id
        nbrs, weights, sources, avoid, pinned = self._neighbors[g][i]
        if self.excluded:
            sources = [j for j in sources if j not in self.excluded]
        got = self.transport.collect(i, sources, k)
        if team.max_age is not None:
            got = {j: m for j, m in got.items() if k - m.step <= team.max_age}
        if not all([m._in_range or numbers_in_range(m) for m in got.values()]):
            # a message that is not finite never reaches a controller
            kept = {j: m for j, m in got.items() if numbers_in_range(m)}
            self._refused[i] = self._refused.get(i, 0) + len(got) - len(kept)
            got = kept
        if team.weighted:
            neighbors = {j: (w, got[j]) for j, w in zip(nbrs, weights) if j in got}
        else:
            neighbors = {j: (1.0, got[j]) for j in nbrs if j in got}
        obstacles = {j: got[j] for j in avoid if j in got and j != i} if avoid is not None else {}
        return _make_inbox(k, t, neighbors, got.get(LEADER) if pinned else None, obstacles)

    def in_team(self, agent: Agent, k: int) -> bool:
        """Whether ``agent`` takes part in step ``k`` (not excluded, not in a dropout gap)."""
        if agent.id in self.excluded:
            return False
        gap = self.team.dropout.get(agent.id)
        return gap is None or not (gap[0] <= k and (gap[1] is None or k < gap[1]))

    def _exclude(self, agent: Agent, k: int, what: str) -> None:
        """Apply the non-finite policy to ``agent`` at step ``k``: stop the run, or take the agent out of the team."""
        if self.team.on_nonfinite == "raise":
            raise NonFiniteError(f"{what} of agent {agent.id} is not finite at step {k} (t = {k * self.team.dt:g} s; "
                                 f"NaN, infinite or beyond {MAX_MAGNITUDE:g}); the run stopped (on_nonfinite="
                                 "'exclude' takes the agent out of the team instead)",
                                 agent=agent.id, step=k)  # fmt: skip
        self.excluded[agent.id] = (k, what)
        self.record.excluded_ids.add(agent.id)

    def step(self, k: int) -> None:
        """Run step ``k`` for the local agents.

        The cyclic garbage collector waits for the end of the step (:func:`gc.disable` during it, the
        collector's state restored after it): what a step makes lives until its agents commit and is then
        freed by reference counting, so a collection inside the step would only walk objects that are about
        to go (and move them to older generations, whose collections walk every object of the process).
        The collector runs between steps, on what outlives them; a step's cyclic garbage (a hook's, say)
        waits at most one step.
        """
        if not gc.isenabled():
            self._step(k)
            return
        gc.disable()
        try:
            self._step(k)
        finally:
            gc.enable()

    def _step(self, k: int) -> None:
        team = self.team
        t = k * team.dt
        g = team.topology.index(k)
        agents = self.agents
        excluded = self.excluded
        whole = not excluded and not team.dropout  # every local agent takes part in step k
        present = agents if whole else [a for a in agents if self.in_team(a, k)]
        for a in present if team.dropout else ():
            if team.dropout.get(a.id) is not None and team.dropout[a.id][1] == k:
                a.plan = None  # back from a dropout: the old plan is stale
        acting = present if self._every_step else [a for a in present if k % a.period == 0]
        decisions = self.strategy.decide(acting, [self.inbox(a, g, k, t) for a in acting]) if acting else []
        for agent, decision in zip(acting, decisions):
            if decision.info.status == NONFINITE_STATUS:
                self._exclude(agent, k, "the solver's input (its reference or QP data overflowed)")
        for hook in self.hooks:
            for agent, decision in zip(acting, decisions):
                hook(k, agent, decision)
        # the decisions by agent, needed when some agent did not decide (or when a next state is out of range)
        by_id = {a.id: d for a, d in zip(acting, decisions)} if excluded or acting is not agents else None
        if by_id is not None:
            u = [_zero(a) if a.id in excluded else by_id[a.id].plan.first_input if a.id in by_id else a.u_prev
                 for a in agents]  # fmt: skip
        else:
            u = [d.plan.first_input for d in decisions]
        applied = u
        if team.disturbance is not None:
            d = _disturbance(team.disturbance, t, np.array([a.x for a in agents]), len(agents),
                             agents[0].controller.m)  # fmt: skip
            for agent, di in zip(agents, d):
                if not in_range(di) and self.in_team(agent, k):
                    self._exclude(agent, k, "the disturbance")
            applied = [ui if a.id in excluded else np.asarray(ui, dtype=float) + di
                       for a, ui, di in zip(agents, u, d)]  # fmt: skip
        x_next = check_states("plant.step", self.plant.step(t, team.dt, [a.x for a in agents], applied),
                              self._sizes)  # fmt: skip
        usual = not excluded and acting is agents  # every local agent decided, in order, and none is excluded
        # the usual step: all commit
        if usual and _all_in_range(agents, x_next, self._outputs_differ, self._row_outputs):
            records: list[StepRecord | None] = [a.commit(d, xn) for a, d, xn in zip(agents, decisions, x_next)]
        else:
            by_id = by_id if by_id is not None else {a.id: d for a, d in zip(acting, decisions)}
            records = self._commit_each(k, x_next, by_id)
        if self.publish_leader:
            self._publish_leader(k + 1)
        whole_next = not excluded and not team.dropout
        alive = self._everyone if whole_next else [self.in_team(a, k + 1) for a in agents]
        step_next, t_next = k + 1, t + team.dt
        self._broadcast([agent.message(step_next, t_next) for agent, ok in zip(agents, alive) if ok])
        stats = [self.transport.stats(a.id) for a in agents] if self._asks_stats else self._no_stats
        refused, self._refused = self._refused, {}
        self.record.add(k, g, records, stats, alive, refused)

    def _commit_each(self, k: int, x_next: list[np.ndarray], by_id: dict[int, Decision]) -> list[StepRecord | None]:
        """Commit agent by agent: those out of the team record nothing, a next state out of range excludes its agent."""
        records: list[StepRecord | None] = []
        for agent, xn in zip(self.agents, x_next):
            if not self.in_team(agent, k):
                records.append(None)  # out of the team: its state is frozen, nothing is recorded
                continue
            if not in_range(xn) or not _output_in_range(agent, xn):
                self._exclude(agent, k, "the next state")
                records.append(None)
                continue
            decision = by_id.get(agent.id)
            records.append(agent.commit(decision, xn) if decision is not None else agent.hold(xn))
        return records

    def _broadcast(self, sent: list[StateMessage]) -> None:
        """Publish the local agents' messages of one step, their range decided together first (for the receivers)."""
        decide_in_range(sent)
        publish = self.transport.publish
        for msg in sent:
            publish(msg)

    def _publish_leader(self, k: int) -> None:
        """Publish the leader's message of step ``k``; a sample that is not finite stops the run."""
        msg = self.team.leader_message(k)
        if msg is not None and not numbers_in_range(msg):
            raise NonFiniteError(f"leader(t) is not finite at step {k} (t = {k * self.team.dt:g} s, or in its "
                                 f"preview; NaN, infinite or beyond {MAX_MAGNITUDE:g}): the run stopped",
                                 step=k)  # fmt: skip
        self.transport.publish(msg)

    def run(self, steps: int, progress: bool | None = None, label: str = "", max_wall_s: float | None = None) -> None:
        """Run steps ``0..steps-1`` (after :meth:`start`), with a progress bar on a terminal.

        Parameters
        ----------
        steps : int
            Number of steps.
        progress : bool, optional
            Show a progress bar (default: only on a terminal).
        label : str
            The progress bar's label.
        max_wall_s : float, optional
            Wall-clock budget of the run (s), checked after every step.

        Raises
        ------
        BudgetExceeded
            The run took longer than ``max_wall_s`` (the message names the step reached).
        """
        self.start()
        start = time.perf_counter()
        for k in tqdm(range(steps), desc=label or "simulate", disable=None if progress is None else not progress,
                      leave=False):  # fmt: skip
            self.step(k)
            if max_wall_s is not None and (elapsed := time.perf_counter() - start) > max_wall_s:
                raise BudgetExceeded(f"the run exceeded max_wall_s = {max_wall_s:g} s: {elapsed:.3g} s after "
                                     f"step {k + 1} of {steps}")  # fmt: skip


def _disturbance(fn: Callable, t: float, x: np.ndarray, N: int, m: int) -> np.ndarray:
    d = numbers(f"disturbance(t, x) at t = {t:g} s", fn(t, x.copy()), f"({N}, {m})")
    if d.shape != (N, m):
        raise DimensionError(f"disturbance(t, x) must return an array of shape ({N}, {m}), got shape {d.shape}")
    return d


def _zero(agent: Agent) -> np.ndarray:
    """Return the input of an agent out of the team: zero (the plant's answer for it is not used)."""
    return np.zeros(agent.controller.m)


def _all_in_range(agents: Sequence[Agent], x_next: Sequence[np.ndarray], outputs: bool,
                  rows: Controller | None = None) -> bool:  # fmt: skip
    """Whether every next state (and, with ``outputs``, its shared output) is in range, decided for all at once.

    The same answer as :func:`in_range` on each state and :func:`_output_in_range` on each agent, from one
    range test over the stacked states and one over the stacked outputs (computed only when every state is
    in range, and kept by each agent); ``False`` sends the step to the agent-by-agent commit, which finds
    the agents out of range.  ``rows`` is the controller every agent shares when its output of stacked states
    is, row for row, its output of each (``output_by_rows``): the outputs are then computed for all the
    agents in one call on the stacked states, each agent keeping its row.
    """
    if rows is None or not outputs:
        if not _stack_in_range(x_next):
            return False
        return not outputs or _stack_in_range([a.output_of(xn) for a, xn in zip(agents, x_next)])
    try:
        states = np.concatenate(x_next, dtype=float).reshape(len(x_next), -1) if x_next else None
    except (ValueError, TypeError):  # not all vectors, or of several sizes: each agent's own output
        states = None
    if states is None or states.shape[1] != rows.n:
        return _all_in_range(agents, x_next, outputs)
    if not in_range(states):
        return False
    ys = np.asarray(rows.output(states), dtype=float)  # (L, p): row i is rows.output(x_next[i])
    ys.setflags(write=False)
    if not in_range(ys):
        return False
    for agent, xn, y in zip(agents, x_next, ys):
        agent.keep_output(xn, y)
    return True


def _stack_in_range(rows: Sequence[np.ndarray]) -> bool:
    """Whether every vector of ``rows`` is in range (:func:`in_range`), tested on their concatenation."""
    try:
        joined = np.concatenate(rows, dtype=float) if rows else np.zeros(0)
    except (ValueError, TypeError):  # not all vectors: each tested alone
        return all(in_range(np.asarray(r, dtype=float)) for r in rows)
    return in_range(joined)


def _output_in_range(agent: Agent, x: np.ndarray) -> bool:
    """Whether the shared output of a state in range is in range too (``C`` may scale it up).

    The output is computed once: the agent keeps it for its message and the record when ``x`` becomes its state.
    """
    return bool(getattr(agent.controller, "output_is_state", False)) or in_range(agent.output_of(x))
