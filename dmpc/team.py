"""A team: its agents, topology, leader and the options every member follows, validated once (:func:`build_team`).

:func:`build_team` checks a team run's :class:`~dmpc.options.TeamOptions` against the team (shapes with
``N``, the pinning against the topology, what the team's controllers can honour) and builds its agents;
everything that cannot be honoured is refused here, before the first step.  :func:`dmpc.simulate`, the
array engine and every process of the runtime run the :class:`Team` it returns.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import graphs
from .agent import Agent
from .controllers.contract import Controller
from .errors import (
    DimensionError,
    GraphError,
    NoSpanningTreeWarning,
    ParameterError,
)
from .messages import LEADER, StateMessage
from .options import TeamOptions, merge_legacy
from .plants.base import AgentPlants, Plant
from .validation import MAX_MAGNITUDE, as_array, in_range, numbers, positive_int

__all__ = ["LeaderSpec", "Team", "build_team", "initial_states"]

LeaderSpec = np.ndarray | Callable[[float], np.ndarray] | None


@dataclass
class Team:
    """A validated team: agents, topology, leader, plant and the options every member follows.

    Built by :func:`build_team`; :func:`dmpc.simulate` and the runtime's member
    processes both run it with a :class:`~dmpc.loop.Scheduler`.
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


def initial_states(team: Team) -> Any:
    """Return the agents' states: (N, n) for agents of one size, else one list per agent."""
    if len({a.controller.n for a in team.agents}) == 1:
        return np.array([a.x for a in team.agents])
    return [a.x.tolist() for a in team.agents]
