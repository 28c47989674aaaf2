"""The one synchronous team loop (SPEC section 4), for every agent kind.

Each step ``k`` the scheduler selects the active graph; every agent that acts
at ``k`` receives, through the transport, the newest message of each of its
in-neighbours (states sampled at ``k`` on ideal links: a Jacobi update, no
agent sees another's ``k+1`` state) and, when pinned, the leader's; it builds
its reference, decides (its fallback when the solve fails); the plant moves
every agent over the step; each agent commits and broadcasts its new state.
The scheduler owns the clock, the graph, the message exchange and the record;
agents own their state, controller, plan and solver workspace.

:func:`simulate` runs a whole team in this process over the in-process bus.
The runtime (:mod:`dmpc.runtime`) runs the same :class:`Scheduler`, one agent
per process, over Zenoh: runtime equals simulate by construction.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from . import graphs
from .agent import Agent, Decision, StepRecord
from .controllers.contract import NONFINITE_STATUS, Controller, Inbox
from .errors import (
    BudgetExceeded,
    DimensionError,
    FallbackWarning,
    GraphError,
    NonFiniteError,
    NoSpanningTreeWarning,
    ParameterError,
    ParameterTypeError,
)
from .messages import LEADER, StateMessage
from .options import MAX_STEPS, TeamOptions, merge_legacy
from .plants.base import AgentPlants, Plant, check_states
from .results import SimulationResult, result_class
from .strategies import Batched, TeamStrategy, make_strategy
from .transports.inprocess import Channel, InProcessBus
from .validation import MAX_MAGNITUDE, as_array, flag, in_range, numbers, positive_float, positive_int

__all__ = ["Hook", "Scheduler", "Team", "build_team", "simulate"]

LeaderSpec = np.ndarray | Callable[[float], np.ndarray] | None
#: A hook is called after every decision: ``hook(step, agent, decision)``.
Hook = Callable[[int, Agent, Decision], None]


# ----------------------------------------------------------------------------- the team
@dataclass
class Team:
    """A validated team: agents, topology, leader, plant and the options every member follows.

    Built by :func:`build_team`; :func:`simulate` and the runtime's member
    processes both run it with a :class:`Scheduler`.
    """

    agents: list[Agent]
    topology: graphs.Topology
    dt: float
    pinning: np.ndarray
    leader: Callable[[float], np.ndarray] | None = None
    leader_output: Callable[[np.ndarray], np.ndarray] | None = None
    leader_kind: str = "leader"
    leader_preview: bool = True
    preview: int = 0
    weighted: bool = False
    collision: np.ndarray | None = None
    disturbance: Callable[[float, np.ndarray], np.ndarray] | None = None
    max_age: int | None = None
    plant: Plant | None = None
    on_nonfinite: str = "raise"
    dropout: dict[int, tuple[int, int | None]] = field(default_factory=dict)
    #: The options the team was built with.
    options: TeamOptions = field(default_factory=TeamOptions)

    @property
    def N(self) -> int:
        """Number of agents."""
        return len(self.agents)

    def leader_message(self, k: int) -> StateMessage | None:
        """Return the leader's message at step ``k`` (its state and, with preview, its next ``preview`` states)."""
        if self.leader is None:
            return None
        t = k * self.dt
        value = self.leader(t)
        future = None
        if self.leader_preview and self.preview:
            future = np.array([self.leader((k + l) * self.dt) for l in range(1, self.preview + 1)])
        out = self.leader_output
        return StateMessage.from_arrays(
            LEADER, k, value, future, t, kind=self.leader_kind, output=None if out is None else out(value),
            output_plan=None if out is None or future is None else out(future),
        )  # fmt: skip


def _as_controllers(controllers: object, N: int) -> list[Controller]:
    if isinstance(controllers, Controller):
        return [controllers] * N
    try:
        ctrls = list(controllers)  # type: ignore[call-overload]
    except TypeError:
        raise ParameterError(
            f"controllers must be a Controller or a sequence of N of them, got {type(controllers).__name__}"
        ) from None
    if len(ctrls) != N:
        raise DimensionError(f"controllers must be one controller or {N} of them (one per agent), got {len(ctrls)}")
    for i, c in enumerate(ctrls):
        if not isinstance(c, Controller):
            raise ParameterError(f"controllers[{i}] does not implement dmpc.Controller, got {type(c).__name__}")
    return ctrls


def _per_agent(name: str, value: object, sizes: Sequence[int], default: float | None = None) -> list[np.ndarray]:
    """Validate an (N, n) array, or a sequence of N vectors of the agents' own sizes."""
    N = len(sizes)
    if value is None:
        if default is None:
            raise ParameterError(f"{name} is required")
        return [np.full(s, default) for s in sizes]
    if len(set(sizes)) == 1:
        arr = as_array(name, value, (N, sizes[0]))
        return [arr[i].copy() for i in range(N)]
    try:
        rows = list(value)  # type: ignore[call-overload]
    except TypeError:
        raise DimensionError(f"{name} must be a sequence of {N} vectors (the agents' sizes {list(sizes)})") from None
    if len(rows) != N:
        raise DimensionError(f"{name} must hold one vector per agent ({N}), got {len(rows)}")
    return [as_array(f"{name}[{i}]", r, (s,)).copy() for i, (r, s) in enumerate(zip(rows, sizes))]


def _leader_function(leader: object, sizes: set[int]) -> Callable[[float], np.ndarray]:
    """Return ``t -> leader value`` checked at every call: numbers, of the shape it had at ``t = 0``.

    A value that is not finite at a later ``t`` is left to the non-finite policy (it stops the run).
    """
    want = " or ".join(f"({s},)" for s in sorted(sizes))

    def check(value: object, what: str) -> np.ndarray:
        arr = numbers(what, value, want)
        if arr.ndim != 1 or arr.shape[0] not in sizes:
            raise DimensionError(f"{what} must be a finite array of shape {want}, got {arr!r}")
        if not in_range(arr):
            raise ParameterError(f"{what} must be finite and at most {MAX_MAGNITUDE:g} in magnitude at t = 0, got "
                                 f"{arr!r}")  # fmt: skip
        return arr

    if callable(leader):
        shape = check(leader(0.0), "leader(t)").shape

        def value(t: float) -> np.ndarray:
            arr = numbers(f"leader(t) at t = {t:g} s", leader(t), want)
            if arr.shape != shape:
                raise DimensionError(f"leader(t) returned shape {arr.shape} at t = {t:g} s but {shape} at t = 0: the "
                                     "leader's value must keep one shape")  # fmt: skip
            return arr

        return value
    state = check(leader, "leader")
    return lambda t: state


def _periods(ctrls: Sequence[Controller]) -> tuple[float, list[int]]:
    """Return the loop's tick (the smallest sampling period) and each agent's period in ticks."""
    periods = [float(c.T) for c in ctrls]
    dt = min(periods)
    ticks = []
    for i, T in enumerate(periods):
        r = round(T / dt)
        if abs(T - r * dt) > 1e-9 * T:
            raise ParameterError(
                f"controllers[{i}] has T = {T:g} s, not an integer multiple of the team's fastest period {dt:g} s"
            )
        ticks.append(int(r))
    return dt, ticks


def _collision_matrix(value: object, N: int) -> np.ndarray | None:
    if value is None or (isinstance(value, str) and value == "all"):
        return np.ones((N, N)) - np.eye(N)
    if isinstance(value, str):
        if value == "communication":
            return None
        raise ParameterError(f"collision_graph must be 'all', 'communication' or an (N, N) array, got {value!r}")
    if np.shape(value) != (N, N):
        raise DimensionError(f"collision_graph must have shape ({N}, {N}), got shape {np.shape(value)}")
    return graphs.validate_adjacency(value, "collision_graph")


def build_team(controllers: object, topology: object, x0: object,
               options: TeamOptions | Mapping[str, Any] | None = None, **legacy: Any) -> Team:  # fmt: skip
    """Validate a team run's options against the team and build its agents.

    Parameters
    ----------
    controllers, topology, x0
        As :func:`simulate`.
    options : TeamOptions or mapping, optional
        The team's options (:class:`~dmpc.options.TeamOptions`; a mapping of option names is made into one).
    **legacy
        The options as keywords (deprecated: a :class:`DeprecationWarning` names ``options=``).

    Returns
    -------
    Team

    Everything that cannot be honoured is refused here, before the first step.
    """
    opts = merge_legacy("build_team", TeamOptions, options, legacy, accepted=("controllers", "topology", "x0"))
    leader, pinning = opts.leader, opts.pinning
    if leader is not None and not isinstance(topology, graphs.Topology):
        # With a leader the condition is that the leader reaches every follower (checked below), not a
        # spanning tree among the followers: a graph built here does not warn about the latter.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NoSpanningTreeWarning)
            topo = graphs.as_topology(topology)
    else:
        topo = graphs.as_topology(topology)
    N = topo.n_agents
    ctrls = _as_controllers(controllers, N)
    ps = {int(c.p) for c in ctrls}
    if len(ps) != 1:
        raise DimensionError(f"every agent must share the output the team agrees on; output sizes p = {sorted(ps)}")
    p = ps.pop()
    dt, ticks = _periods(ctrls)
    exchange, solver = opts.exchange, opts.solver
    xs = _per_agent("x0", x0, [c.n for c in ctrls])
    us = _per_agent("u0", opts.u0, [c.m for c in ctrls], default=0.0)
    off = None if opts.offsets is None else as_array("offsets", opts.offsets, (N, p)).copy()
    if off is not None:
        off.setflags(write=False)

    b = np.zeros(N)
    leader_fn = leader_out = None
    leader_kind = "leader"
    if leader is not None:
        sizes = {p} | ({ctrls[0].n} if len({c.n for c in ctrls}) == 1 else set())
        leader_fn = _leader_function(leader, sizes)
        if leader_fn(0.0).shape[0] != p:
            # The leader's value is a state of the team's state space: its output is the first controller's map.
            leader_out = ctrls[0].output
            if len({c.kind for c in ctrls}) == 1:
                leader_kind = ctrls[0].kind
        if pinning is None:
            raise ParameterError("pinning (b_i, shape (N,)) is required with leader=")
        b = graphs.validate_pinning(pinning, N)
        if not np.any(b > 0):
            raise GraphError("pinning must pin at least one follower to the leader (some b_i > 0)")
        if not topo.leader_reaches_all(b):
            warnings.warn("the leader does not reach every follower even in the union of the graphs",
                          NoSpanningTreeWarning, 3)  # fmt: skip
    elif pinning is not None:
        raise ParameterError("pinning was given without leader=")

    multirate = any(r > 1 for r in ticks)
    if multirate and (exchange == "plan" or any(c.exchange == "plan" for c in ctrls)):
        raise ParameterError("a team with several sampling periods cannot exchange plans (their time grids differ)")
    if multirate and leader_fn is not None and opts.leader_preview:
        raise ParameterError("a team with several sampling periods needs leader_preview=False")
    avoiding = [bool(getattr(c, "avoids_collisions", False)) for c in ctrls]
    if opts.collision_graph is not None and not any(avoiding):
        raise ParameterError("collision_graph= was given, but no controller of the team avoids collisions")
    coll = _collision_matrix(opts.collision_graph, N) if any(avoiding) else None
    disturbance = opts.disturbance
    if disturbance is not None and (len({c.n for c in ctrls}) > 1 or len({c.m for c in ctrls}) > 1):
        raise ParameterError("disturbance=(t, x) -> (N, m) needs agents of one state and input size; use a plant")
    gaps = _dropout(opts.dropout, N)
    given = {"solver": solver, "solver_settings": opts.solver_settings,
             "estimate_disturbance": opts.estimate_disturbance}  # fmt: skip
    agents = [
        Agent(i, ctrls[i], xs[i], us[i], pinning=b[i], offsets=off, exchange=exchange, period=ticks[i],
              **{k: v for k, v in given.items() if v not in (None, False)})
        for i in range(N)
    ]  # fmt: skip
    plant = opts.plant
    if plant is None:
        own: dict[int, Any] = {}  # agents sharing a controller share its plant (one vectorised call)
        plant = AgentPlants([own.setdefault(id(c), c.plant()) for c in ctrls])
    preview = max((c.Hp for c in ctrls), default=0)
    return Team(agents, topo, dt, b, leader_fn, leader_out, leader_kind, bool(opts.leader_preview), preview,
                bool(opts.weighted), coll, disturbance, opts.max_age, plant, opts.on_nonfinite, gaps,
                opts)  # fmt: skip


def _hooks(hooks: object) -> list[Hook]:
    """Validate ``hooks``: a sequence of callables ``hook(step, agent, decision)``."""
    if callable(hooks) or isinstance(hooks, (str, bytes)) or not isinstance(hooks, Sequence):
        raise ParameterTypeError(f"hooks must be a sequence of callables hook(step, agent, decision), got {hooks!r}")
    bad = [i for i, h in enumerate(hooks) if not callable(h)]
    if bad:
        raise ParameterTypeError(f"hooks[{bad[0]}] is not callable: {hooks[bad[0]]!r}")
    return list(hooks)


def _dropout(value: Mapping[int, object] | None, N: int) -> dict[int, tuple[int, int | None]]:
    """Validate ``{agent: step}`` (leaves for good) or ``{agent: (leave, rejoin)}``."""
    out: dict[int, tuple[int, int | None]] = {}
    if value is None:
        return out
    if not isinstance(value, Mapping):
        raise ParameterError(f"dropout must map agents to a step or a (leave, rejoin) pair, got {value!r}")
    for agent, gap in value.items():
        i = positive_int("dropout agent", agent, minimum=0, maximum=N - 1)
        if isinstance(gap, (tuple, list)) and len(gap) not in (1, 2):
            raise ParameterError(f"dropout[{i}] must be a step or a (leave, rejoin) pair, got {gap!r}")
        leave, rejoin = (gap, None) if not isinstance(gap, (tuple, list)) else (*tuple(gap), None)[:2]
        leave = positive_int(f"dropout[{i}] leave step", leave, minimum=0)
        if rejoin is not None:
            rejoin = positive_int(f"dropout[{i}] rejoin step", rejoin, minimum=leave + 1)
        out[i] = (leave, rejoin)
    return out


# ----------------------------------------------------------------------------- the loop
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
        # In-neighbour lists (indices, weights) as Python tuples, converted once per distinct graph.
        topo, lists = team.topology, {}
        self._neighbors: list[list[tuple[tuple[int, ...], tuple[float, ...]]]] = []
        for g in range(topo.n_graphs):
            nb = topo.neighbors(g)
            if id(nb) not in lists:
                lists[id(nb)] = [(tuple(idx.tolist()), tuple(w.tolist())) for idx, w in nb]
            self._neighbors.append(lists[id(nb)])
        self._avoid = None
        if team.collision is not None:
            self._avoid = [[int(j) for j in np.flatnonzero(team.collision[i] > 0) if j != i] for i in range(team.N)]
        self.record = Recorder(team, self.local)
        #: Agents taken out of the team by the non-finite policy: id -> (step, what was not finite).
        self.excluded: dict[int, tuple[int, str]] = {}
        self._refused: dict[int, int] = {}
        #: The newest message checked for finiteness per sender, and the answer.
        self._checked: dict[int, tuple[StateMessage, bool]] = {}

    # ------------------------------------------------------------------ step pieces
    def start(self) -> None:
        """Publish the local agents' states of step 0 (and the leader's)."""
        if self.publish_leader:
            self._publish_leader(0)
        for agent in self.agents:
            if self.in_team(agent, 0):
                self.transport.publish(agent.message(0, 0.0))

    def inbox(self, agent: Agent, g: int, k: int, t: float) -> Inbox:
        """Collect agent's messages of step ``k`` through the transport (graph ``g`` active)."""
        team = self.team
        i = agent.id
        nbrs, weights = self._neighbors[g][i]
        pinned = agent.pinning > 0.0 and team.leader is not None
        avoid = self._avoid[i] if self._avoid is not None and getattr(agent.controller, "avoids_collisions", False) \
            else None  # fmt: skip
        sources = list(nbrs)
        if avoid is not None:
            sources = sorted(set(sources) | set(avoid))
        elif getattr(agent.controller, "avoids_collisions", False):
            avoid = sources  # collision_graph="communication": avoid the in-neighbours
        if pinned:
            sources.append(LEADER)
        if self.excluded:
            sources = [j for j in sources if j not in self.excluded]
        got = self.transport.collect(i, sources, k)
        if team.max_age is not None:
            got = {j: m for j, m in got.items() if k - m.step <= team.max_age}
        refused = [j for j, m in got.items() if not self._finite(j, m)]
        if refused:  # a message that is not finite never reaches a controller
            self._refused[i] = self._refused.get(i, 0) + len(refused)
            got = {j: m for j, m in got.items() if j not in refused}
        neighbors = {j: (w if team.weighted else 1.0, got[j]) for j, w in zip(nbrs, weights) if j in got}
        obstacles = {j: got[j] for j in avoid if j in got and j != i} if avoid is not None else {}
        return Inbox(k, t, neighbors, got.get(LEADER) if pinned else None, obstacles)

    def _finite(self, sender: int, msg: StateMessage) -> bool:
        """``_finite_message(msg)``, computed once per message: the receivers of one broadcast share the answer."""
        seen = self._checked.get(sender)
        if seen is not None and seen[0] is msg:
            return seen[1]
        ok = _finite_message(msg)
        self._checked[sender] = (msg, ok)
        return ok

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
        """Run step ``k`` for the local agents."""
        team = self.team
        t = k * team.dt
        g = team.topology.index(k)
        present = [a for a in self.agents if self.in_team(a, k)]
        for a in present:
            if self.team.dropout.get(a.id) is not None and self.team.dropout[a.id][1] == k:
                a.plan = None  # back from a dropout: the old plan is stale
        acting = [a for a in present if k % a.period == 0]
        decisions = self.strategy.decide(acting, [self.inbox(a, g, k, t) for a in acting]) if acting else []
        for agent, decision in zip(acting, decisions):
            if decision.info.status == NONFINITE_STATUS:
                self._exclude(agent, k, "the solver's input (its reference or QP data overflowed)")
        for hook in self.hooks:
            for agent, decision in zip(acting, decisions):
                hook(k, agent, decision)
        by_id = {a.id: d for a, d in zip(acting, decisions)}
        excluded = self.excluded
        u = [_zero(a) if a.id in excluded else by_id[a.id].plan.first_input if a.id in by_id else a.u_prev
             for a in self.agents]  # fmt: skip
        applied = u
        if team.disturbance is not None:
            d = _disturbance(team.disturbance, t, np.array([a.x for a in self.agents]), len(self.agents),
                             self.agents[0].controller.m)  # fmt: skip
            for agent, di in zip(self.agents, d):
                if not in_range(di) and self.in_team(agent, k):
                    self._exclude(agent, k, "the disturbance")
            applied = [ui if a.id in excluded else np.asarray(ui, dtype=float) + di
                       for a, ui, di in zip(self.agents, u, d)]  # fmt: skip
        x_next = check_states("plant.step", self.plant.step(t, team.dt, [a.x for a in self.agents], applied),
                              [a.controller.n for a in self.agents])  # fmt: skip
        records: list[StepRecord | None] = []
        for agent, xn in zip(self.agents, x_next):
            if not self.in_team(agent, k):
                records.append(None)  # out of the team: its state is frozen, nothing is recorded
                continue
            if not in_range(xn) or not _output_in_range(agent.controller, xn):
                self._exclude(agent, k, "the next state")
                records.append(None)
                continue
            decision = by_id.get(agent.id)
            records.append(agent.commit(decision, xn) if decision is not None else agent.hold(xn))
        if self.publish_leader:
            self._publish_leader(k + 1)
        for agent in self.agents:
            if self.in_team(agent, k + 1):
                self.transport.publish(agent.message(k + 1, t + team.dt))
        stats = []
        for a in self.agents:
            st = dict(self.transport.stats(a.id))
            st["refused_messages"] = self._refused.pop(a.id, 0)
            stats.append(st)
        self.record.add(k, g, records, stats, [self.in_team(a, k + 1) for a in self.agents])

    def _publish_leader(self, k: int) -> None:
        """Publish the leader's message of step ``k``; a sample that is not finite stops the run."""
        msg = self.team.leader_message(k)
        if msg is not None and not _finite_message(msg):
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


def _finite_message(msg: StateMessage) -> bool:
    """Whether every number a message carries is finite and within :data:`~dmpc.validation.MAX_MAGNITUDE`."""
    values = [msg.state, msg.output or (), *(msg.plan or ()), *(msg.output_plan or ()), *msg.extras.values()]
    return all(-MAX_MAGNITUDE <= v <= MAX_MAGNITUDE for row in values for v in row)


def _zero(agent: Agent) -> np.ndarray:
    """Return the input of an agent out of the team: zero (the plant's answer for it is not used)."""
    return np.zeros(agent.controller.m)


def _output_in_range(ctrl: Controller, x: np.ndarray) -> bool:
    """Whether the shared output of a state in range is in range too (``C`` may scale it up)."""
    return bool(getattr(ctrl, "output_is_state", False)) or in_range(np.asarray(ctrl.output(x), dtype=float))


# ----------------------------------------------------------------------------- the record
class Recorder:
    """Per-step arrays of the local agents, assembled into a :class:`~dmpc.results.SimulationResult`.

    A step an agent spent out of the team (excluded by the non-finite policy,
    in a dropout gap) is recorded as NaN states and inputs, status
    ``"excluded"`` or ``"dropped out"``, and ``alive = False``.

    Each step is stored as one column over the local agents (one (L, n) array
    of states when their sizes agree, one list of statuses, one (L, ...) array
    per controller field and per transport statistic), so a long run of many
    agents holds a few objects per step rather than several per agent-step.
    """

    def __init__(self, team: Team, local: Sequence[int]):
        self.team = team
        self.local = list(local)
        agents = [team.agents[i] for i in self.local]
        gaps = team.dropout
        self._n = [a.controller.n for a in agents]
        self._m = [a.controller.m for a in agents]
        self._p = [a.controller.p for a in agents]
        self.graph_index: list[int] = []
        self.fields: dict[str, tuple[int, ...]] = {}
        for a in agents:
            self.fields.update({k: tuple(v) for k, v in a.controller.record_fields.items()})
        #: Agents excluded by the non-finite policy (their gaps are recorded as "excluded").
        self.excluded_ids: set[int] = set()
        # One entry per sample (x, y, alive: steps + 1) or per step (the rest).
        self._alive: list[list[bool]] = []
        self._x: list[Any] = []
        self._y: list[np.ndarray] = []
        self._u: list[Any] = []
        self._du: list[Any] = []
        self._table: dict[str, list[list[Any]]] = {"status": [], "solve_time": [], "iterations": [], "fallback": []}
        self._extras: list[dict[str, np.ndarray]] = []
        self._stats: list[dict[str, np.ndarray]] = []
        self._sample(agents, [not (a.id in gaps and gaps[a.id][0] == 0) for a in agents])

    def _column(self, values: list[np.ndarray], sizes: list[int]) -> Any:
        """Return one step's vectors of the local agents: an (L, size) array when the sizes agree, else the list."""
        return np.array(values).reshape(len(values), sizes[0]) if len(set(sizes)) <= 1 and values else values

    def _sample(self, agents: Sequence[Agent], alive: Sequence[bool]) -> None:
        """Record the agents' states and outputs (NaN for those out of the team) and who is in the team."""
        self._alive.append([bool(ok) for ok in alive])
        self._x.append(self._column([a.x.copy() if ok else np.full(a.x.shape, np.nan)
                                     for a, ok in zip(agents, alive)], self._n))  # fmt: skip
        ys = [np.asarray(a.y, dtype=float) if ok else np.full(a.controller.p, np.nan) for a, ok in zip(agents, alive)]
        self._y.append(self._column(ys, self._p))

    def add(
        self, k: int, g: int, records: Sequence[StepRecord | None], stats: Sequence[dict[str, Any]],
        alive: Sequence[bool],
    ) -> None:  # fmt: skip
        """Record step ``k`` (``None`` for an agent out of the team) and who is in the team at ``k + 1``."""
        self.graph_index.append(g)
        agents = [self.team.agents[i] for i in self.local]
        rows: list[StepRecord] = []
        for agent, rec in zip(agents, records):
            if rec is None:
                status = "excluded" if agent.id in self.excluded_ids else "dropped out"
                nan = np.full(agent.controller.m, np.nan)
                rec = StepRecord(nan, nan, status, float("nan"), 0, False, {})
            rows.append(rec)
        self._u.append(self._column([r.u for r in rows], self._m))
        self._du.append(self._column([r.du for r in rows], self._m))
        for attr, column in self._table.items():
            column.append([getattr(r, attr) for r in rows])
        if self.fields:
            self._extras.append(_fill(self.fields, [r.extras for r in rows]))
        shapes = {name: np.shape(v) for st in stats for name, v in st.items()}
        self._stats.append(_fill(shapes, stats))
        self._sample(agents, alive)

    @property
    def steps(self) -> int:
        """Steps recorded."""
        return len(self.graph_index)

    def arrays(self) -> dict[str, Any]:
        """Return the record as arrays over the local agents (first axis: steps or samples)."""
        steps, L = self.steps, len(self.local)
        out: dict[str, Any] = {"graph_index": np.array(self.graph_index, dtype=int)}
        out["y"] = np.stack(self._y) if L else np.zeros((steps + 1, 0, 0))
        homogeneous_n, homogeneous_m = len(set(self._n)) <= 1, len(set(self._m)) <= 1
        out["x"] = _stacked(self._x, steps + 1, L, self._n) if homogeneous_n else None
        out["agent_states"] = None if homogeneous_n else _per_agent_arrays(self._x, self._n)
        out["u"] = _stacked(self._u, steps, L, self._m) if homogeneous_m else None
        out["du"] = _stacked(self._du, steps, L, self._m) if homogeneous_m else None
        out["agent_inputs"] = None if homogeneous_m else _per_agent_arrays(self._u, self._m)
        for attr, dtype in (("status", str), ("solve_time", float), ("iterations", int), ("fallback", bool)):
            out[attr] = np.array(self._table[attr], dtype=dtype).reshape(steps, L)
        extras: dict[str, np.ndarray] = {}
        for name, shape in self.fields.items():
            extras[name] = _steps_of(name, self._extras, steps, L, shape)
        names = sorted({name for per in self._stats for name in per})
        for name in names:
            shape = next(per[name].shape[1:] for per in self._stats if name in per)
            extras[name] = _steps_of(name, self._stats, steps, L, shape)
        if "refused_messages" in extras and not np.nansum(extras["refused_messages"]):
            del extras["refused_messages"]  # recorded only when some message was refused
        alive = np.array(self._alive, dtype=bool).reshape(steps + 1, L)
        if not alive.all():
            extras["alive"] = alive
        out["extras"] = extras
        return out


def _fill(shapes: Mapping[str, tuple[int, ...]], per_agent: Sequence[Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """Gather one step's per-agent dicts into ``name -> (L, *shape)`` arrays, NaN where an agent has no value."""
    out = {}
    for name, shape in shapes.items():
        arr = np.full((len(per_agent), *shape), np.nan)
        for j, values in enumerate(per_agent):
            if name in values:
                arr[j] = values[name]
        out[name] = arr
    return out


def _steps_of(name: str, per_step: Sequence[Mapping[str, np.ndarray]], steps: int, L: int,
              shape: tuple[int, ...]) -> np.ndarray:  # fmt: skip
    """Stack ``per_step[k][name]`` (L, *shape) over the steps into (steps, L, *shape), NaN where a step lacks it."""
    arr = np.full((steps, L, *shape), np.nan)
    for k, per in enumerate(per_step):
        if name in per:
            arr[k] = per[name]
    return arr


def _stacked(columns: Sequence[Any], samples: int, L: int, sizes: Sequence[int]) -> np.ndarray:
    """Stack per-sample (L, size) columns of agents of one size into (samples, L, size)."""
    return np.stack(columns) if columns and L else np.zeros((samples, L, sizes[0] if sizes else 0))


def _per_agent_arrays(columns: Sequence[Any], sizes: Sequence[int]) -> tuple[np.ndarray, ...]:
    """Split per-sample lists over agents of several sizes into one (samples, size_j) array per agent."""
    return tuple(np.array([col[j] for col in columns]).reshape(len(columns), s) for j, s in enumerate(sizes))


def _kind(ctrls: Sequence[Controller]) -> str:
    kinds = {c.kind for c in ctrls}
    return kinds.pop() if len(kinds) == 1 else "mixed"


def _describe(ctrls: Sequence[Controller]) -> Any:
    if len({id(c) for c in ctrls}) == 1:
        return ctrls[0].describe()
    return [c.describe() for c in ctrls]


def team_result(team: Team, arrays: Mapping[str, Any], meta: dict[str, Any], leader_traj: np.ndarray | None,
                ) -> SimulationResult:  # fmt: skip
    """Build the result of the team's kind from recorded arrays (the simulator's and the runtime's)."""
    ctrls = [a.controller for a in team.agents]
    steps = arrays["graph_index"].shape[0]
    t = np.arange(steps + 1) * team.dt
    extras = dict(arrays["extras"])
    if team.agents[0].offsets is not None:
        extras["offsets"] = np.array(team.agents[0].offsets)
    if leader_traj is not None and leader_traj.shape[1] != ctrls[0].p:
        extras["leader_output"] = np.array([ctrls[0].output(v) for v in leader_traj])
    kind = _kind(ctrls)
    return result_class(kind)(kind=kind, t=t, y=arrays["y"], u=arrays["u"], du=arrays["du"], status=arrays["status"],
               solve_time=arrays["solve_time"], iterations=arrays["iterations"], fallback=arrays["fallback"],
               graph_index=arrays["graph_index"], T=team.dt, x=arrays["x"], leader=leader_traj, meta=meta,
               extras=extras, agent_states=arrays["agent_states"], agent_inputs=arrays["agent_inputs"])  # fmt: skip


def run_meta(team: Team, **options: Any) -> dict[str, Any]:
    """Return the metadata every team run records: the controllers, topology, initial states and options."""
    ctrls = [a.controller for a in team.agents]
    x0 = initial_states(team)  # the agents' states now (a run passes x0= from before its first step)
    first = ctrls[0]
    names = {"y": list(getattr(first, "output_names", ()))}
    units = {"y": list(getattr(first, "output_units", ()))}
    if len({c.n for c in ctrls}) == 1:
        names["x"] = list(getattr(first, "state_names", ()))
        units["x"] = list(getattr(first, "state_units", ()))
    if len({c.m for c in ctrls}) == 1:
        names["u"] = list(getattr(first, "input_names", ()))
        units["u"] = list(getattr(first, "input_units", ()))
    return {
        "controller": _describe(ctrls),
        "kind": _kind(ctrls),
        "names": names,
        "units": units,
        "topology": team.topology.describe(),
        "N": team.N,
        "T": team.dt,
        "periods": [a.period for a in team.agents],
        "pinning": team.pinning if team.leader is not None else None,
        "leader_preview": team.leader_preview,
        "weighted": team.weighted,
        "max_age": team.max_age,
        "plant": team.plant.describe() if team.plant is not None else None,
        "x0": x0,
        **options,
    }


# ----------------------------------------------------------------------------- the public entry point
def simulate(
    controllers: Controller | Sequence[Controller],
    topology: object,
    x0: object,
    steps: int,
    options: TeamOptions | Mapping[str, Any] | None = None,
    *,
    channel: Channel | None = None,
    strategy: TeamStrategy | str | None = None,
    hooks: Sequence[Hook] = (),
    engine: str | None = None,
    progress: bool | None = None,
    label: str = "",
    seed: int | None = None,
    max_wall_s: float | None = None,
    **legacy: Any,
) -> SimulationResult:
    """Run any team in the synchronous loop.

    Parameters
    ----------
    controllers : Controller or sequence of N Controllers
        One controller shared by all agents (each agent still gets its own
        workspace), or one per agent; kinds may be mixed (linear MPC, unicycle
        NMPC, sampled fixed-time laws) as long as they share the output size
        ``p``.  Agents whose sampling periods differ run on the fastest
        period's clock (the others decide every ``T_i / T_min`` ticks).
    topology : Topology, (N, N) array or sequence of (N, N) arrays
        Communication topology; ``a[i, j] > 0`` iff ``i`` receives from ``j``.
        A sequence switches periodically every step.
    x0 : array_like, shape (N, n), or sequence of N vectors
        Initial states (a sequence for agents of different state sizes).
    steps : int
        Number of steps (>= 1).
    options : TeamOptions or mapping, optional
        The team's options (:class:`~dmpc.options.TeamOptions`: solver, leader and pinning, offsets,
        exchange, max_age, plant, NaN policy, dropouts, ...; a mapping of option names is made into one).
        Defaults: :class:`~dmpc.options.TeamOptions()`.
    channel : Channel, optional
        Lossy / delayed links between agents; agents use the newest state they have.
    strategy : TeamStrategy or {"per-agent", "batched"}, optional
        How the decisions of one step are computed (default: each agent alone).
    hooks : sequence of callable, optional
        ``hook(step, agent, decision)`` after every decision (e.g.
        :class:`dmpc.bench.QPRecorder`).
    engine : {"agents", "arrays"}, optional
        ``"agents"``: the per-agent loop (:class:`Scheduler`, the reference
        semantics and what the runtime's processes run); ``"arrays"``: the
        array engine (:mod:`dmpc.engine`: the team's states, plans and
        messages as arrays, every stage of a step one array operation), which
        refuses a team it cannot run with a :class:`~dmpc.errors.ParameterError`
        naming why.  ``None`` (default) chooses the array engine for teams it
        can run whose solves are exact in both engines (unconstrained
        controllers, no solver named, ``"batched"``, ``"daqp"``;
        :func:`dmpc.engine.choose_engine`).  ``meta["engine"]`` says which ran.
    progress : bool, optional
        Show a progress bar (default: only on a terminal).
    label : str
        Recorded in the metadata and used by the CLI tables.
    seed : int, optional
        Recorded in the metadata (the loop itself is deterministic).
    max_wall_s : float, optional
        Wall-clock budget (s), checked after every step: a run that stalls (a solver
        that slows to a crawl, a plant that hangs on a step) ends with
        :class:`~dmpc.errors.BudgetExceeded` instead of running on.
    **legacy
        The fields of :class:`~dmpc.options.TeamOptions` as keywords (``solver="daqp"``,
        ``leader=...``): deprecated, they work as ``options=`` does and issue a
        :class:`DeprecationWarning` naming the new spelling.  Any other keyword is refused with the
        closest name.

    Returns
    -------
    SimulationResult
        Of the class registered for the team's kind.

    Raises
    ------
    DimensionError
        ``x0``, ``u0``, ``offsets`` or the leader do not match the team.
    ParameterError, GraphError
        Invalid steps, options, leader or pinning, or an option no agent can honour.
    ParameterTypeError
        An option that does not exist (the message names the closest one).
    BudgetExceeded
        The run took longer than ``max_wall_s``.
    """
    opts = merge_legacy("simulate", TeamOptions, options, legacy, accepted=_SIMULATE_ARGS)
    prepared = prepare_run(controllers, topology, x0, steps, opts, channel=channel, strategy=strategy, hooks=hooks,
                           progress=progress, label=label, seed=seed, max_wall_s=max_wall_s)  # fmt: skip
    return run_prepared([prepared], engine)[0]


#: The parameters of :func:`simulate` besides its options (for the did-you-mean of a misspelled keyword).
_SIMULATE_ARGS = ("options", "channel", "strategy", "hooks", "engine", "progress", "label", "seed", "max_wall_s")


@dataclass
class PreparedRun:
    """A run of :func:`simulate`, validated and with its team built, before the first step.

    Attributes
    ----------
    team : Team
        Built with ``options`` (``solver="batched"`` becomes the ``Batched`` strategy and no solver).
    steps : int
    options : TeamOptions
        The team options given (``solver="batched"`` included).
    strategy : TeamStrategy or None
        The strategy of the per-agent loop (``Batched`` for ``solver="batched"``).
    given_strategy : object
        The ``strategy=`` given (``None`` when none was).
    channel : Channel or None
    hooks : list of callable
    progress : bool or None
    label : str
    seed : int or None
    max_wall_s : float or None
    """

    team: Team
    steps: int
    options: TeamOptions
    strategy: Any
    given_strategy: Any
    channel: Channel | None = None
    hooks: list[Hook] = field(default_factory=list)
    progress: bool | None = None
    label: str = ""
    seed: int | None = None
    max_wall_s: float | None = None

    @property
    def solver(self) -> str | None:
        """The solver name given (``"batched"`` included)."""
        return self.options.solver


def prepare_run(controllers: object, topology: object, x0: object, steps: int, options: TeamOptions, *,
                channel: Channel | None = None, strategy: Any = None, hooks: Sequence[Hook] = (),
                progress: bool | None = None, label: str = "", seed: int | None = None,
                max_wall_s: float | None = None) -> PreparedRun:  # fmt: skip
    """Validate a run of :func:`simulate` (same parameters) and build its team; nothing runs yet."""
    steps = positive_int("steps", steps, maximum=MAX_STEPS)
    if max_wall_s is not None:
        max_wall_s = positive_float("max_wall_s", max_wall_s)
    if progress is not None:
        progress = flag("progress", progress)
    if not isinstance(label, str):
        raise ParameterTypeError(f"label must be a str, got {label!r}")
    hooks = _hooks(hooks)
    if seed is not None:
        seed = positive_int("seed", seed, minimum=0)
    given = strategy
    team_options = options
    if options.solver == "batched":
        if strategy is not None:
            raise ParameterError("solver='batched' selects the Batched strategy; do not pass strategy= as well")
        strategy = Batched(**(options.solver_settings or {}))
        team_options = options.replace(solver=None, solver_settings=None)
    team = build_team(controllers, topology, x0, team_options)
    return PreparedRun(team, steps, options, strategy, given, channel, hooks, progress, label, seed, max_wall_s)


def run_prepared(runs: Sequence[PreparedRun], engine: str | None = None) -> list[SimulationResult]:
    """Run prepared runs on the engine :func:`dmpc.engine.choose_engine` picks; return their results in order.

    Several runs (:func:`dmpc.studies.simulate_batch`) share controllers, topology and options; on the
    array engine they are stepped together as one batch, on the per-agent loop one after the other.
    """
    from .engine import choose_engine, run_arrays

    first = runs[0]
    chosen = choose_engine(engine, first.team, strategy=first.given_strategy, hooks=first.hooks,
                           solver=first.solver, solver_settings=first.options.solver_settings)  # fmt: skip
    starts = [initial_states(r.team) for r in runs]
    if chosen == "arrays":
        leaders = {id(r.options.leader) for r in runs}
        outcomes = run_arrays([r.team for r in runs], [r.channel for r in runs], first.steps, first.options,
                              shared_leader=len(leaders) == 1, progress=first.progress,
                              label=first.label if len(runs) == 1 else "simulate_batch",
                              max_wall_s=first.max_wall_s)  # fmt: skip
        done = [(o.arrays, o.excluded, o.strategy, o.transport, r.solver) for o, r in zip(outcomes, runs)]
    else:
        done = []
        for r in runs:
            bus = InProcessBus(r.channel, N=r.team.N)
            sched = Scheduler(r.team, bus, strategy=r.strategy, hooks=r.hooks)
            sched.run(r.steps, r.progress, r.label, max_wall_s=r.max_wall_s)
            solver = "batched" if isinstance(sched.strategy, Batched) else (None if r.solver == "batched" else r.solver)
            done.append((sched.record.arrays(), sched.excluded, sched.strategy.describe(), bus.describe(), solver))
    out = []
    for r, x_start, (arrays, excluded, described, transport, solver) in zip(runs, starts, done):
        out.append(finish_run(r.team, r.steps, arrays, r.options, engine=chosen, strategy=described,
                              transport=transport, excluded=excluded, x0=x_start, label=r.label, solver=solver,
                              channel=r.channel, seed=r.seed))  # fmt: skip
    return out


def initial_states(team: Team) -> Any:
    """Return the agents' states: (N, n) for agents of one size, else one list per agent."""
    if len({a.controller.n for a in team.agents}) == 1:
        return np.array([a.x for a in team.agents])
    return [a.x.tolist() for a in team.agents]


def finish_run(team: Team, steps: int, arrays: Mapping[str, Any], options: TeamOptions, *, engine: str,
               strategy: dict[str, Any], transport: dict[str, Any], excluded: Mapping[int, tuple[int, str]],
               x0: Any, label: str, solver: str | None, channel: Channel | None,
               seed: int | None) -> SimulationResult:  # fmt: skip
    """Build a run's result from its record (either engine's) and its options; warn when it mostly fell back."""
    leader_traj = None
    if team.leader is not None:
        leader_traj = np.array([team.leader(k * team.dt) for k in range(steps + 1)])
    leader, collision_graph, disturbance = options.leader, options.collision_graph, options.disturbance
    meta = run_meta(
        team, label=label, steps=steps, solver=solver, solver_settings=options.solver_settings or {},
        exchange=options.exchange, strategy=strategy,
        leader=None if leader is None else (repr(leader) if callable(leader) else np.asarray(leader)),
        channel=None if channel is None else channel.describe(), transport=transport, seed=seed, tol=options.tol,
        disturbance=None if disturbance is None else repr(disturbance),
        estimate_disturbance=options.estimate_disturbance,
        collision_graph=collision_graph if collision_graph is None or isinstance(collision_graph, str)
        else np.asarray(collision_graph),
        on_nonfinite=options.on_nonfinite, dropout={str(i): list(g) for i, g in team.dropout.items()},
        excluded={str(i): {"step": k, "what": what} for i, (k, what) in excluded.items()},
        fallback_warning=options.fallback_warning, engine=engine, x0=x0,
    )  # fmt: skip
    result = team_result(team, arrays, meta, leader_traj)
    warn_fallbacks(result, options.fallback_warning)
    return result


def warn_fallbacks(result: SimulationResult, threshold: float) -> None:
    """Issue a :class:`~dmpc.errors.FallbackWarning` when the run's fallback share passes ``threshold``."""
    share = result.fallback_share()
    if share > threshold:
        per_agent = result.fallback.sum(axis=0)
        worst = int(np.argmax(per_agent))
        warnings.warn(
            f"{share:.0%} of the decisions fell back to the shifted plan (agent {worst}: {int(per_agent[worst])} of "
            f"{result.steps} steps; statuses {sorted(set(result.status[result.fallback].tolist()))[:4]}): the run's "
            "numbers mostly reflect the fallback; check the solver and its settings", FallbackWarning, 3,
        )  # fmt: skip
