"""The synchronous DMPC loop (SPEC section 4).

Each step ``k``: the scheduler selects the active graph, every agent
receives the states its in-neighbours broadcast at ``k`` (a Jacobi update: no
agent sees another's ``k+1`` state), builds its reference, solves its QP,
applies ``u(k)`` and broadcasts ``x(k+1)``.  The scheduler owns the clock,
the graph, the message exchange and the record; agents own their state,
controller and solver workspace.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from . import graphs
from .agent import Agent, StepRecord
from .bus import Channel, InProcessBus
from .errors import DimensionError, GraphError, NoSpanningTreeWarning, ParameterError
from .messages import LEADER, StateMessage
from .mpc.condensed import CondensedMPC, SolveInfo
from .results import SimulationResult
from .validation import as_array, positive_int

LeaderSpec = np.ndarray | Callable[[float], np.ndarray] | None


def simulate(
    controller: CondensedMPC | Sequence[CondensedMPC],
    topology: object,
    x0: object,
    steps: int,
    *,
    u0: object = None,
    solver: str = "osqp",
    solver_settings: dict[str, Any] | None = None,
    leader: LeaderSpec = None,
    pinning: object = None,
    leader_preview: bool = True,
    weighted: bool = False,
    channel: Channel | None = None,
    exchange: str = "state",
    disturbance: Callable[[float, np.ndarray], np.ndarray] | None = None,
    estimate_disturbance: bool = False,
    progress: bool | None = None,
    seed: int | None = None,
    label: str = "",
    tol: float | None = None,
) -> SimulationResult:
    """Run the synchronous DMPC loop.

    Parameters
    ----------
    controller : CondensedMPC or sequence of CondensedMPC
        One controller shared by all agents (each agent still gets its own
        solver workspace), or one per agent; all must share ``n``, ``m`` and ``T``.
    topology : Topology, (N, N) array or sequence of (N, N) arrays
        Communication topology; ``a[i, j] > 0`` iff ``i`` receives from ``j``.
        A sequence switches periodically every step.
    x0 : array_like, shape (N, n)
        Initial states.
    steps : int
        Number of steps (>= 1).
    u0 : array_like, shape (N, m), optional
        Inputs before the first step (``u(-1)``); zero by default.
    solver : str
        Backend name (``solvers.available()``), or ``"batched"`` to solve all
        agents' QPs in one call (one shared controller only).
    solver_settings : dict, optional
        Settings for the backend.
    leader : array_like (n,) or callable, optional
        Leader-follower variant: the leader's (constant) state, or a function
        ``t -> x_0(t)`` (an external reference trajectory).  Pinned followers
        receive the leader's state and, for a trajectory, its next ``Hp``
        states.
    pinning : array_like, shape (N,), optional
        ``b_i >= 0``, required with ``leader``.
    leader_preview : bool
        With a leader trajectory, send pinned followers the leader's next
        ``Hp`` states (default); ``False`` sends only its current state (the
        information the thesis's fixed-time observers get).
    weighted : bool
        Use ``a_ij`` as reference weights (otherwise the thesis's (3.14):
        every in-neighbour counts once).
    channel : Channel, optional
        Lossy / delayed links; agents use the newest state they have.
    exchange : {"state", "plan"}
        ``"state"``: agents broadcast ``x(k)`` and the reference is the
        thesis's one-step average (3.14), held over the horizon; ``"plan"``:
        agents also broadcast their predicted states and the reference is
        averaged per prediction step (removes the lag behind a moving leader).
    disturbance : callable, optional
        ``disturbance(t, x) -> (N, m)``: unknown matched input disturbance,
        sampled at ``t = kT`` from the states ``x`` (N, n) and held over the
        step, ``x_i+ = A x_i + B (u_i + d_i)``; the agents do not know it.
    estimate_disturbance : bool
        Each agent estimates a matched disturbance from its last transition
        and holds it over its prediction (offset-free; see :class:`Agent`).
    progress : bool, optional
        Show a progress bar (default: only on a terminal).
    seed : int, optional
        Recorded in the metadata (the loop itself is deterministic).
    label : str
        Recorded in the metadata and used by the CLI tables.
    tol : float, optional
        Consensus tolerance recorded in the metadata (used by ``summary``).

    Returns
    -------
    SimulationResult

    Raises
    ------
    DimensionError
        ``x0`` or ``u0`` do not match the topology size and the controller.
    ParameterError, GraphError
        Invalid steps, leader or pinning.
    """
    topo = graphs.as_topology(topology)
    N = topo.n_agents
    controllers = _controllers(controller, N)
    n, m, T = controllers[0].n, controllers[0].m, controllers[0].model.T
    steps = positive_int("steps", steps)
    x0 = as_array("x0", x0, (N, n))
    u0 = np.zeros((N, m)) if u0 is None else as_array("u0", u0, (N, m))
    b = np.zeros(N)
    leader_fn = None
    if leader is not None:
        leader_fn = _leader_function(leader, n)
        if pinning is None:
            raise ParameterError("pinning (b_i, shape (N,)) is required with leader=")
        b = graphs.validate_pinning(pinning, N)
        if not np.any(b > 0):
            raise GraphError("pinning must pin at least one follower to the leader (some b_i > 0)")
        if not graphs.leader_reaches_all(topo.union(), b):
            warnings.warn(
                "the leader does not reach every follower even in the union of the graphs", NoSpanningTreeWarning, 2
            )
    elif pinning is not None:
        raise ParameterError("pinning was given without leader=")
    if exchange not in ("state", "plan"):
        raise ParameterError(f"exchange must be 'state' or 'plan', got {exchange!r}")
    with_plan = exchange == "plan"
    batched = solver == "batched"
    if batched and len({id(c) for c in controllers}) != 1:
        raise ParameterError("solver='batched' needs one controller shared by all agents")
    agents = [
        Agent(
            i,
            controllers[i],
            x0[i],
            u0[i],
            solver=solver,
            solver_settings=solver_settings,
            pinning=b[i],
            exchange=exchange,
            estimate_disturbance=estimate_disturbance,
        )
        for i in range(N)
    ]
    batch = _make_batch(controllers[0]) if batched else None
    bus = InProcessBus(channel)
    Hp = max(c.Hp for c in controllers)

    X = np.zeros((steps + 1, N, n))
    U = np.zeros((steps, N, m))
    dU = np.zeros((steps, N, m))
    gidx = np.zeros(steps, dtype=int)
    times = np.zeros((steps, N))
    iters = np.zeros((steps, N), dtype=int)
    status = np.empty((steps, N), dtype=object)
    fallback = np.zeros((steps, N), dtype=bool)
    X[0] = x0
    leader_traj = np.zeros((steps + 1, n)) if leader_fn else None
    for agent in agents:
        bus.publish(agent.message(0, 0.0))

    for k in tqdm(range(steps), desc=label or "simulate", disable=None if progress is None else not progress,
                  leave=False):  # fmt: skip
        t = k * T
        adj = topo.adjacency(k)
        gidx[k] = topo.index(k)
        leader_msg = None
        if leader_fn is not None:
            future = np.array([leader_fn((k + l) * T) for l in range(1, Hp + 1)]) if leader_preview else None
            leader_traj[k] = leader_fn(t)
            leader_msg = StateMessage.from_arrays(LEADER, k, leader_traj[k], future, t)
        inboxes = []
        for i in range(N):
            sources = graphs.in_neighbors(adj, i)
            received = bus.inbox(i, sources, k)
            inboxes.append({j: (adj[i, j] if weighted else 1.0, msg) for j, msg in received.items()})
        dist = _disturbance(disturbance, t, X[k], N, m)
        if batch is None:
            records = [agent.decide(inboxes[i], leader_msg, dist[i]) for i, agent in enumerate(agents)]
        else:
            records = _decide_batched(agents, inboxes, leader_msg, batch, dist)
        for i, (agent, rec) in enumerate(zip(agents, records)):
            U[k, i], dU[k, i], status[k, i] = rec.u, rec.du, rec.status
            times[k, i], iters[k, i], fallback[k, i] = rec.solve_time, rec.iterations, rec.fallback
            X[k + 1, i] = agent.x
            bus.publish(agent.message(k + 1, t + T, with_plan))
    if leader_traj is not None:
        leader_traj[steps] = leader_fn(steps * T)

    meta = {
        "label": label,
        "controller": [c.describe() for c in controllers] if len({id(c) for c in controllers}) > 1
        else controllers[0].describe(),
        "topology": topo.describe(),
        "x0": x0, "u0": u0, "steps": steps, "T": T, "solver": solver, "solver_settings": solver_settings or {},
        "weighted": weighted, "exchange": exchange, "leader_preview": leader_preview,
        "pinning": b if leader_fn else None,
        "leader": None if leader_fn is None else (repr(leader) if callable(leader) else np.asarray(leader)),
        "channel": None if channel is None else channel.describe(), "seed": seed, "tol": tol,
        "disturbance": None if disturbance is None else repr(disturbance),
        "estimate_disturbance": estimate_disturbance,
    }  # fmt: skip
    return SimulationResult(X, U, dU, gidx, times, status.astype(str), iters.astype(int), fallback, T,
                            leader_traj, meta)  # fmt: skip


def _controllers(controller: object, N: int) -> list[CondensedMPC]:
    if isinstance(controller, CondensedMPC):
        return [controller] * N
    ctrls = list(controller)  # type: ignore[call-overload]
    if len(ctrls) != N:
        raise DimensionError(f"controller must be one CondensedMPC or {N} of them (one per agent), got {len(ctrls)}")
    for i, c in enumerate(ctrls):
        if not isinstance(c, CondensedMPC):
            raise ParameterError(f"controller[{i}] must be a CondensedMPC, got {type(c).__name__}")
    ref = ctrls[0]
    for i, c in enumerate(ctrls[1:], start=1):
        if (c.n, c.m, c.model.T) != (ref.n, ref.m, ref.model.T):
            got, want = (c.n, c.m, c.model.T), (ref.n, ref.m, ref.model.T)
            raise DimensionError(f"controller[{i}] has (n, m, T) = {got}, controller[0] has {want}")
    return ctrls


def _leader_function(leader: object, n: int) -> Callable[[float], np.ndarray]:
    if callable(leader):
        first = np.asarray(leader(0.0), dtype=float)
        if first.shape != (n,) or not np.all(np.isfinite(first)):
            raise DimensionError(f"leader(t) must return a finite array of shape ({n},), got shape {first.shape}")
        return lambda t: np.asarray(leader(t), dtype=float)
    state = as_array("leader", leader, (n,))
    return lambda t: state


def _disturbance(fn: Callable | None, t: float, x: np.ndarray, N: int, m: int) -> np.ndarray:
    if fn is None:
        return np.zeros((N, m))
    d = np.asarray(fn(t, x.copy()), dtype=float)
    if d.shape != (N, m) or not np.all(np.isfinite(d)):
        raise DimensionError(f"disturbance(t, x) must return a finite array of shape ({N}, {m}), got shape {d.shape}")
    return d


def _make_batch(mpc: CondensedMPC) -> Any:
    from solvers import BatchedQP

    return BatchedQP(mpc.P, mpc.C)


def _decide_batched(
    agents: list[Agent], inboxes: list[dict], leader_msg: StateMessage | None, batch: Any, dist: np.ndarray
) -> list[StepRecord]:
    mpc = agents[0].controller
    vecs = [a.problem(a.reference(inboxes[i], leader_msg)) for i, a in enumerate(agents)]
    q = np.vstack([v[0] for v in vecs])
    lo = np.vstack([v[1] for v in vecs])
    hi = np.vstack([v[2] for v in vecs])
    sol = batch.solve(q, lo, hi)
    per_agent_time = float(getattr(sol, "solve_time", 0.0)) / len(agents)
    iterations = np.asarray(getattr(sol, "iterations", np.zeros(len(agents))), dtype=int).reshape(-1)
    records = []
    for i, agent in enumerate(agents):
        z = sol.z[i]
        st = str(sol.status[i])
        found = bool(sol.found[i]) and bool(np.all(np.isfinite(z)))
        its = int(iterations[i]) if iterations.size == len(agents) else 0
        info = SolveInfo(st, per_agent_time, its, found, "batched", z, z[mpc.n_w :])
        records.append(agent.commit(z[: mpc.n_w].reshape(mpc.Hu, mpc.m), info, dist[i]))
    return records
