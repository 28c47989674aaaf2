"""A team of NMPC unicycles in the synchronous Jacobi loop (SPEC sections 4 and 7).

Each step ``k``, every agent, using only the messages broadcast at ``k`` (its
neighbours' poses ``x_j(k)`` and predicted poses ``x_j(k+1..k+N)``, and the
leader's preview for pinned agents), builds its reference

    r_i(l) = ( sum_j a_ij (x_j(l) - delta_j) + b_i x_0(l) ) / ( sum_j a_ij + b_i ) + delta_i,   l = k+1..k+N

(positions with the formation offsets ``delta`` (world frame); headings as a
circular mean, unwrapped next to the agent's own), solves its NLP with the
avoidance constraints against the predicted positions of the robots it hears
(``collision_graph``), re-solves from other initial guesses when the solution
still uses avoidance slack (``restarts``), applies the first input and
broadcasts its new pose and predicted poses.  On a solver failure it applies
its shifted previous plan.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from .. import graphs, io
from ..bus import Channel, InProcessBus
from ..errors import DimensionError, GraphError, NoSpanningTreeWarning, ParameterError
from ..messages import LEADER, StateMessage
from ..results import SimulationResult
from ..validation import as_array, positive_float, positive_int
from .controller import NMPCInfo, NMPCSolution, UnicycleNMPC
from .unicycle import exact_step, rollout

__all__ = [
    "UnicycleAgent",
    "UnicycleFleetResult",
    "UnicycleStep",
    "load_fleet_result",
    "plot_paths",
    "simulate_unicycles",
]

LeaderSpec = np.ndarray | Callable[[float], np.ndarray] | None


# ----------------------------------------------------------------------------- agent
@dataclass(frozen=True)
class UnicycleStep:
    """What one unicycle agent did at one step.

    Attributes
    ----------
    u : numpy.ndarray, shape (2,)
        Applied ``(v, omega)``.
    reference : numpy.ndarray, shape (3,)
        First reference pose ``r_i(k+1)``.
    status : str
        IPOPT status.
    solve_time : float
        Seconds in the solver.
    iterations : int
        IPOPT iterations.
    fallback : bool
        Whether the shifted previous plan was applied.
    max_slack : float
        Largest avoidance slack of the solution (m^2).
    """

    u: np.ndarray
    reference: np.ndarray
    status: str
    solve_time: float
    iterations: int
    fallback: bool
    max_slack: float


class UnicycleAgent:
    """One NMPC unicycle: its pose, controller, last solution and formation offset.

    Parameters
    ----------
    agent_id : int
        Index in the team.
    controller : UnicycleNMPC
        The NLP (may be shared: the warm start is the agent's own).
    x0 : array_like, shape (3,)
        Initial pose ``(x, y, theta)``.
    offsets : array_like, shape (N_agents, 2)
        Formation offsets of every agent (the formation specification, known
        to all); row ``agent_id`` is this agent's.
    u0 : array_like, shape (2,), optional
        Input before the first step (zero by default).
    pinning : float
        Leader weight ``b_i``.
    feedforward : bool
        Use the input implied by the reference path as ``u_ref`` of the weight ``R``.
    warm_start : bool
        Warm-start from the shifted previous solution (cold starts otherwise).
    consistency : float
        Weight of the deviation from the path this agent broadcast (see
        :meth:`UnicycleNMPC.solve`); 0 disables it.
    restarts : bool
        When the solution uses avoidance slack above ``slack_tol`` (m^2),
        re-solve from a straight and two swerving initial guesses and keep the
        best (see :meth:`_restart`).
    slack_tol : float
        Slack threshold of the restarts, m^2.
    """

    def __init__(
        self,
        agent_id: int,
        controller: UnicycleNMPC,
        x0: object,
        offsets: np.ndarray,
        u0: object = None,
        pinning: float = 0.0,
        feedforward: bool = True,
        warm_start: bool = True,
        consistency: float = 0.0,
        restarts: bool = True,
        slack_tol: float = 1e-3,
    ) -> None:
        self.id = int(agent_id)
        self.controller = controller
        self.x = as_array(f"x0[{agent_id}]", x0, (3,)).copy()
        self.u_prev = np.zeros(2) if u0 is None else as_array(f"u0[{agent_id}]", u0, (2,)).copy()
        self.offsets = np.asarray(offsets, dtype=float)
        self.pinning = float(pinning)
        self.feedforward = bool(feedforward)
        self.use_warm_start = bool(warm_start)
        self.consistency = float(consistency)
        self.restarts = bool(restarts)
        self.slack_tol = float(slack_tol)
        self.plan: np.ndarray | None = None
        self.solution: NMPCSolution | None = None

    # ------------------------------------------------------------------ messages
    def predicted_states(self) -> np.ndarray:
        """Poses ``x(k+1..k+N)`` (N, 3): the RK4 rollout of the remaining plan (the pose held before any plan)."""
        N = self.controller.N
        if self.plan is None:
            return np.tile(self.x, (N, 1))
        shifted = np.vstack([self.plan[1:], self.plan[-1:]])
        return rollout(self.x, shifted, self.controller.T, self.controller.settings.substeps)

    def message(self, step: int, time: float = 0.0) -> StateMessage:
        """Broadcast of the pose and the predicted poses."""
        return StateMessage.from_arrays(self.id, step, self.x, self.predicted_states(), time)

    # ------------------------------------------------------------------ reference
    def reference(self, inbox: Mapping[int, tuple[float, StateMessage]], leader: StateMessage | None) -> np.ndarray:
        """Return the reference poses ``r_i(k+1..k+N)`` (N, 3) from the received messages (see the module docstring).

        Without neighbours and leader the reference is the agent's own
        predicted path (it holds its course).
        """
        N = self.controller.N
        own = self.predicted_states()
        pos = np.zeros((N, 2))
        cs = np.zeros((N, 2))
        total = 0.0
        for j, (a_ij, msg) in inbox.items():
            traj = _trajectory(msg, N)
            pos += a_ij * (traj[:, :2] - self.offsets[j])
            cs += a_ij * np.column_stack([np.cos(traj[:, 2]), np.sin(traj[:, 2])])
            total += a_ij
        if leader is not None and self.pinning > 0:
            traj = _trajectory(leader, N)
            pos += self.pinning * traj[:, :2]
            cs += self.pinning * np.column_stack([np.cos(traj[:, 2]), np.sin(traj[:, 2])])
            total += self.pinning
        if total == 0.0:
            return own
        pos = pos / total + self.offsets[self.id]
        heading = np.arctan2(cs[:, 1], cs[:, 0])
        # Unwrap along the horizon, then put the first heading within pi of the agent's own.
        heading = np.unwrap(heading)
        heading = heading - 2 * np.pi * np.round((heading[0] - self.x[2]) / (2 * np.pi))
        return np.column_stack([pos, heading])

    def input_reference(self, ref: np.ndarray) -> np.ndarray | None:
        """Feedforward ``(v, omega)`` (N, 2) implied by the reference path, clipped to the bounds."""
        if not self.feedforward:
            return None
        T = self.controller.T
        path = np.vstack([self.x[None, :], ref])
        d = np.diff(path, axis=0)[1:] / T  # differences along the reference, (N-1, 3)
        d = np.vstack([d[:1], d])
        th = ref[:, 2]
        v = d[:, 0] * np.cos(th) + d[:, 1] * np.sin(th)
        s = self.controller.settings
        return np.clip(np.column_stack([v, d[:, 2]]), s.u_lower, s.u_upper)

    # ------------------------------------------------------------------ decision
    def decide(
        self,
        inbox: Mapping[int, tuple[float, StateMessage]],
        leader: StateMessage | None,
        obstacles: Mapping[int, StateMessage],
    ) -> tuple[UnicycleStep, NMPCInfo]:
        """Solve this step's NLP, apply the first input (or the fallback) and advance the pose.

        Parameters
        ----------
        inbox : mapping of int to (float, StateMessage)
            Objective neighbours: weight ``a_ij`` and newest message.
        leader : StateMessage, optional
            The leader's pose and preview (used when pinned).
        obstacles : mapping of int to StateMessage
            Robots to avoid (their predicted positions).
        """
        ctrl = self.controller
        ref = self.reference(inbox, leader)
        neighbors = None
        if ctrl.M and obstacles:
            neighbors = np.stack([_trajectory(m, ctrl.N)[:, :2] for m in obstacles.values()])
        warm = ctrl.shift(self.solution, self.x) if (self.use_warm_start and self.solution is not None) else None
        own = self.predicted_states()[:, :2] if (self.consistency > 0 and self.plan is not None) else None
        kw = dict(u_prev=self.u_prev, u_ref=self.input_reference(ref), neighbors=neighbors, own_plan=own,
                  consistency=self.consistency)  # fmt: skip
        plan, info = ctrl.solve(self.x, ref, warm_start=warm, **kw)
        if self.restarts and neighbors is not None and info.max_slack > self.slack_tol:
            plan, info = self._restart(ref, plan, info, kw)
        fallback = not info.success
        if fallback:
            plan = self._fallback_plan()
            # Keep the previous (shifted) point as the next warm start.
            self.solution = warm if warm is not None else None
        else:
            self.solution = info.solution
        u = plan[0].copy()
        self.plan = plan
        self.x = exact_step(self.x, u, ctrl.T)
        self.u_prev = u
        step = UnicycleStep(u, ref[0].copy(), info.status, info.solve_time, info.iterations, fallback, info.max_slack)
        return step, info

    def _restart(
        self, ref: np.ndarray, plan: np.ndarray, info: NMPCInfo, kw: dict[str, Any]
    ) -> tuple[np.ndarray, NMPCInfo]:
        """Re-solve from a straight and two swerving guesses; keep the cheapest successful solution.

        A warm start that passes a neighbour on one side cannot cross over to
        the other side without violating the avoidance constraint, so IPOPT can
        stop in a local minimum with positive slack; other initial guesses
        often find a collision-free one.  Solve times and iterations add up.
        """
        ctrl = self.controller
        s = ctrl.settings
        v = float(np.clip(max(self.u_prev[0], 0.5 * s.v_bounds[1]), *s.v_bounds))
        total_time, total_iter = info.solve_time, info.iterations
        best = (plan, info)
        for w in (0.0, 0.5 * s.omega_bounds[1], 0.5 * s.omega_bounds[0]):
            guess = ctrl.guess_from_inputs(self.x, np.tile([v, w], (ctrl.N, 1)))
            p2, i2 = ctrl.solve(self.x, ref, warm_start=guess, **kw)
            total_time += i2.solve_time
            total_iter += i2.iterations
            b_info = best[1]
            better_slack = i2.max_slack < b_info.max_slack - 1e-9
            if i2.success and (not b_info.success or better_slack or (i2.max_slack <= self.slack_tol
                                                                      and i2.cost < b_info.cost)):  # fmt: skip
                best = (p2, i2)
        plan, info = best
        return plan, replace(info, solve_time=total_time, iterations=total_iter)

    def _fallback_plan(self) -> np.ndarray:
        """Return the previous plan shifted by one step, or a stop within the rate bounds when there is none."""
        s = self.controller.settings
        if self.plan is not None:
            return np.vstack([self.plan[1:], self.plan[-1:]])
        u = self.u_prev + np.clip(-self.u_prev, s.du_lower, s.du_upper)
        return np.tile(np.clip(u, s.u_lower, s.u_upper), (self.controller.N, 1))


def _trajectory(message: StateMessage, N: int) -> np.ndarray:
    """Return the sender's predicted poses (N, 3), or its pose held over the horizon."""
    plan = message.plan_array
    if plan is not None and plan.shape == (N, 3):
        return plan
    if plan is not None and plan.ndim == 2 and plan.shape[1] == 3 and plan.shape[0] > 0:
        idx = np.minimum(np.arange(N), plan.shape[0] - 1)  # other horizon: truncate or hold the last pose
        return plan[idx]
    return np.tile(message.state_array, (N, 1))


# ----------------------------------------------------------------------------- result
@dataclass
class UnicycleFleetResult(SimulationResult):
    """Closed-loop run of a team of NMPC unicycles.

    Adds to :class:`~dmpc.results.SimulationResult` (``x`` (steps+1, N, 3)
    poses, ``u`` (steps, N, 2) inputs ``(v, omega)``, ``status``,
    ``solve_time``, ``iterations``, ``fallback`` (steps, N)):

    Attributes
    ----------
    min_distance : numpy.ndarray, shape (steps+1,)
        Smallest distance between two robots at each step, m (``inf`` for one robot).
    reference : numpy.ndarray, shape (steps, N, 3)
        First reference pose ``r_i(k+1)`` of each agent.
    slack : numpy.ndarray, shape (steps, N)
        Largest avoidance slack of each solution, m^2.
    offsets : numpy.ndarray, shape (N, 2)
        Formation offsets.
    """

    min_distance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reference: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    slack: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    _KIND = "UnicycleFleetResult"
    _EXTRA_ARRAYS = ("min_distance", "reference", "slack", "offsets")

    def formation_error(self) -> np.ndarray:
        """``max_i ||p_i - (p_0 + delta_i)||`` per step (steps+1,), m; needs a leader."""
        if self.leader is None:
            raise ParameterError("formation_error needs a leader-follower run (leader=...)")
        target = self.leader[:, None, :2] + self.offsets[None, :, :]
        return np.max(np.linalg.norm(self.x[:, :, :2] - target, axis=2), axis=1)

    def settling_time(self, tol: float) -> float:
        """First time after which the formation error stays ``<= tol`` m (``inf`` if never)."""
        tol = positive_float("tol", tol)
        err = self.formation_error()
        above = np.flatnonzero(err > tol)
        if above.size == 0:
            return 0.0
        k = int(above[-1]) + 1
        return float("inf") if k > self.steps else k * self.T

    def peak_v(self) -> float:
        """``max |v|``, m/s."""
        return float(np.max(np.abs(self.u[:, :, 0]))) if self.u.size else 0.0

    def peak_omega(self) -> float:
        """``max |omega|``, rad/s."""
        return float(np.max(np.abs(self.u[:, :, 1]))) if self.u.size else 0.0

    def summary(self, tol: float | None = None, components: object = None) -> dict[str, Any]:
        """One table row: formation settling time, min distance, peaks, energy, solver statistics."""
        tol = float(tol or self.meta.get("tol") or 0.05)
        row: dict[str, Any] = {"label": self.meta.get("label", ""), "tol": tol}
        if self.leader is not None:
            row["settling_time_s"] = self.settling_time(tol)
            row["final_formation_error"] = float(self.formation_error()[-1])
        d_min = self.meta.get("collision_radius")
        row.update(
            min_distance=float(np.min(self.min_distance)) if self.min_distance.size else float("inf"),
            d_min=d_min,
            peak_abs_v=self.peak_v(),
            peak_abs_omega=self.peak_omega(),
            input_energy=self.input_energy(),
            median_solve_ms=float(np.median(self.solve_time) * 1e3) if self.solve_time.size else 0.0,
            max_solve_ms=float(np.max(self.solve_time) * 1e3) if self.solve_time.size else 0.0,
            median_iterations=float(np.median(self.iterations)) if self.iterations.size else 0.0,
            fallbacks=self.solver_failures(),
        )
        return row

    def plot(self, **kwargs: Any) -> Any:
        """Figure with the x-y paths (left) and ``v``, ``omega`` and the minimum distance over time (right)."""
        from matplotlib.figure import Figure

        title = kwargs.get("title", self.meta.get("label", ""))
        fig = Figure(figsize=kwargs.get("figsize", (11, 6)), constrained_layout=True)
        grid = fig.add_gridspec(3, 2, width_ratios=[1.2, 1])
        ax = fig.add_subplot(grid[:, 0])
        plot_paths(self, ax)
        t = self.t
        axes = [fig.add_subplot(grid[r, 1]) for r in range(3)]
        for i in range(self.x.shape[1]):
            axes[0].step(t[:-1], self.u[:, i, 0], where="post", lw=1, label=f"robot {i + 1}")
            axes[1].step(t[:-1], self.u[:, i, 1], where="post", lw=1)
        lo, hi = (np.asarray(b) for b in self.meta.get("controller", {}).get("u_bounds", [[np.nan] * 2] * 2))
        for a, c in ((axes[0], 0), (axes[1], 1)):
            for b in (lo[c], hi[c]):
                a.axhline(b, color="k", ls=":", lw=0.8)
        axes[0].set_ylabel("v (m/s)")
        axes[1].set_ylabel("omega (rad/s)")
        axes[0].legend(fontsize=7, ncol=2)
        if self.x.shape[1] > 1:
            axes[2].plot(t, self.min_distance, "k", lw=1)
            if self.meta.get("collision_radius"):
                axes[2].axhline(float(self.meta["collision_radius"]), color="tab:red", ls="--", lw=1, label="d_min")
                axes[2].legend(fontsize=7)
            axes[2].set_ylabel("min distance (m)")
        elif self.leader is not None:
            axes[2].plot(t, self.formation_error(), "k", lw=1)
            axes[2].set_ylabel("position error (m)")
        axes[2].set_xlabel("t (s)")
        if title:
            fig.suptitle(title)
        return fig


def plot_paths(result: UnicycleFleetResult, ax: Any) -> Any:
    """Draw the x-y paths of a fleet run (leader dashed, start circles, end triangles) into ``ax``."""
    for i in range(result.x.shape[1]):
        (line,) = ax.plot(result.x[:, i, 0], result.x[:, i, 1], lw=1.2, label=f"robot {i + 1}")
        ax.plot(result.x[0, i, 0], result.x[0, i, 1], "o", color=line.get_color(), ms=5)
        th = result.x[-1, i, 2]
        ax.plot(result.x[-1, i, 0], result.x[-1, i, 1], marker=(3, 0, np.degrees(th) - 90), color=line.get_color(),
                ms=8, ls="none")  # fmt: skip
    if result.leader is not None:
        ax.plot(result.leader[:, 0], result.leader[:, 1], "k--", lw=1, label="leader")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=7)
    return ax


def load_fleet_result(path: str | Path) -> UnicycleFleetResult:
    """Read a result written by :meth:`UnicycleFleetResult.save`."""
    arrays, doc = io.load_arrays(path)
    if doc.get("kind") != "UnicycleFleetResult":
        raise ParameterError(f"{path} holds a {doc.get('kind')!r}, not a UnicycleFleetResult")
    meta = dict(doc["meta"])
    T = float(meta.pop("T"))
    leader = arrays.pop("leader", None)
    return UnicycleFleetResult(T=T, leader=leader, meta=meta, **arrays)


# ----------------------------------------------------------------------------- loop
def simulate_unicycles(
    controller: UnicycleNMPC | Sequence[UnicycleNMPC],
    topology: object,
    x0: object,
    steps: int,
    *,
    leader: LeaderSpec = None,
    pinning: object = None,
    offsets: object = None,
    u0: object = None,
    collision_graph: object = "all",
    channel: Channel | None = None,
    weighted: bool = False,
    feedforward: bool = True,
    warm_start: bool = True,
    consistency: float = 0.0,
    restarts: bool = True,
    progress: bool | None = None,
    seed: int | None = None,
    label: str = "",
    tol: float | None = None,
) -> UnicycleFleetResult:
    """Run a team of NMPC unicycles in the synchronous (Jacobi) loop.

    Parameters
    ----------
    controller : UnicycleNMPC or sequence of UnicycleNMPC
        One controller shared by all agents (each keeps its own warm start) or one per agent (same ``T``).
    topology : Topology, (N, N) array or sequence of arrays
        Communication graph of the objective; ``a[i, j] > 0`` iff ``i`` receives from ``j``.
    x0 : array_like, shape (N, 3)
        Initial poses ``(x, y, theta)``.
    steps : int
        Number of sampling steps.
    leader : array_like (3,) or callable, optional
        Leader pose (constant) or trajectory ``t -> (x, y, theta)``; pinned
        agents receive its pose and its next ``N`` poses.
    pinning : array_like, shape (N,), optional
        ``b_i >= 0``, required with ``leader``.
    offsets : array_like, shape (N, 2), optional
        Formation offsets ``delta_i`` (world frame, m) relative to the leader
        (or to the consensus point); zero by default.
    u0 : array_like, shape (N, 2), optional
        Inputs before the first step.
    collision_graph : {"all", "communication"} or (N, N) array
        Which robots each agent avoids: every robot (all broadcasts are heard,
        default), its communication in-neighbours, or ``c[i, j] > 0``.
        Only used by controllers with ``collision_radius``.
    channel : Channel, optional
        Lossy / delayed links (applied to every message).
    weighted : bool
        Use ``a_ij`` as weights (otherwise every in-neighbour counts once).
    feedforward : bool
        Input reference from the reference path (see :class:`UnicycleAgent`).
    warm_start : bool
        Warm-start every solve from the shifted previous solution.
    consistency : float
        Weight (1/m^2) of each agent's deviation from the path it broadcast at
        the previous step (0: off); see :meth:`UnicycleNMPC.solve`.
    restarts : bool
        Re-solve from other initial guesses when a solution uses avoidance
        slack (see :class:`UnicycleAgent`).
    progress : bool, optional
        Progress bar (default: only on a terminal).
    seed, label, tol
        Recorded in the metadata (``tol``: formation tolerance of ``summary``, m).

    Returns
    -------
    UnicycleFleetResult

    Raises
    ------
    DimensionError, ParameterError, GraphError
        Inconsistent shapes, steps, leader, pinning or collision graph.
    """
    topo = graphs.as_topology(topology)
    N = topo.n_agents
    ctrls = _controllers(controller, N)
    T = ctrls[0].T
    steps = positive_int("steps", steps)
    x0 = as_array("x0", x0, (N, 3))
    u0 = np.zeros((N, 2)) if u0 is None else as_array("u0", u0, (N, 2))
    offsets = np.zeros((N, 2)) if offsets is None else as_array("offsets", offsets, (N, 2))
    b = np.zeros(N)
    leader_fn = None
    if leader is not None:
        leader_fn = _leader_function(leader)
        if pinning is None:
            raise ParameterError("pinning (b_i, shape (N,)) is required with leader=")
        b = graphs.validate_pinning(pinning, N)
        if not np.any(b > 0):
            raise GraphError("pinning must pin at least one robot to the leader (some b_i > 0)")
        if not graphs.leader_reaches_all(topo.union(), b):
            warnings.warn("the leader does not reach every robot even in the union of the graphs",
                          NoSpanningTreeWarning, 2)  # fmt: skip
    elif pinning is not None:
        raise ParameterError("pinning was given without leader=")
    coll = _collision_matrix(collision_graph, N)
    agents = [
        UnicycleAgent(
            i,
            ctrls[i],
            x0[i],
            offsets,
            u0[i],
            b[i],
            feedforward=feedforward,
            warm_start=warm_start,
            consistency=consistency,
            restarts=restarts,
        )
        for i in range(N)
    ]
    bus = InProcessBus(channel)
    Hmax = max(c.N for c in ctrls)

    X = np.zeros((steps + 1, N, 3))
    U = np.zeros((steps, N, 2))
    REF = np.zeros((steps, N, 3))
    times = np.zeros((steps, N))
    iters = np.zeros((steps, N), dtype=int)
    status = np.empty((steps, N), dtype=object)
    fallback = np.zeros((steps, N), dtype=bool)
    slack = np.zeros((steps, N))
    gidx = np.zeros(steps, dtype=int)
    X[0] = x0
    leader_traj = np.zeros((steps + 1, 3)) if leader_fn else None
    for agent in agents:
        bus.publish(agent.message(0, 0.0))

    for k in tqdm(range(steps), desc=label or "simulate_unicycles", disable=None if progress is None else not progress,
                  leave=False):  # fmt: skip
        t = k * T
        adj = topo.adjacency(k)
        gidx[k] = topo.index(k)
        leader_msg = None
        if leader_fn is not None:
            leader_traj[k] = leader_fn(t)
            future = np.array([leader_fn((k + l) * T) for l in range(1, Hmax + 1)])
            leader_msg = StateMessage.from_arrays(LEADER, k, leader_traj[k], future, t)
        # Jacobi: every agent decides from the messages of step k before anyone publishes k+1.
        decisions = []
        for i, agent in enumerate(agents):
            comm = graphs.in_neighbors(adj, i)
            avoid = np.flatnonzero(coll[i] > 0) if coll is not None else comm
            avoid = [int(j) for j in avoid if j != i]
            received = bus.inbox(i, sorted({int(j) for j in comm} | set(avoid)), k)
            inbox = {int(j): (adj[i, j] if weighted else 1.0, received[int(j)]) for j in comm if int(j) in received}
            obstacles = {j: received[j] for j in avoid if j in received}
            decisions.append(agent.decide(inbox, leader_msg, obstacles)[0])
        for i, (agent, rec) in enumerate(zip(agents, decisions, strict=True)):
            U[k, i], REF[k, i], status[k, i] = rec.u, rec.reference, rec.status
            times[k, i], iters[k, i], fallback[k, i] = rec.solve_time, rec.iterations, rec.fallback
            slack[k, i] = rec.max_slack
            X[k + 1, i] = agent.x
            bus.publish(agent.message(k + 1, t + T))
    if leader_traj is not None:
        leader_traj[steps] = leader_fn(steps * T)

    dU = np.diff(np.concatenate([u0[None], U]), axis=0)
    radius = ctrls[0].settings.collision_radius
    meta = {
        "label": label,
        "controller": ctrls[0].describe() if len({id(c) for c in ctrls}) == 1 else [c.describe() for c in ctrls],
        "topology": topo.describe(),
        "x0": x0, "u0": u0, "steps": steps, "T": T, "offsets": offsets, "weighted": weighted,
        "pinning": b if leader_fn else None,
        "leader": None if leader_fn is None else (repr(leader) if callable(leader) else np.asarray(leader)),
        "collision_graph": collision_graph if isinstance(collision_graph, str) else np.asarray(collision_graph),
        "collision_radius": radius, "feedforward": feedforward, "warm_start": warm_start,
        "consistency": consistency, "restarts": restarts,
        "channel": None if channel is None else channel.describe(), "seed": seed, "tol": tol,
        "plant": "exact unicycle solution, inputs held over T",
    }  # fmt: skip
    if isinstance(meta["controller"], list):
        meta["controller"] = meta["controller"][0] | {"per_agent": meta["controller"]}
    return UnicycleFleetResult(
        X, U, dU, gidx, times, status.astype(str), iters, fallback, T, leader_traj, meta,
        min_distance=_min_distance(X), reference=REF, slack=slack, offsets=offsets,
    )  # fmt: skip


def _min_distance(X: np.ndarray) -> np.ndarray:
    """Smallest pairwise distance between robots per step (steps+1,)."""
    n = X.shape[1]
    if n < 2:
        return np.full(X.shape[0], np.inf)
    p = X[:, :, :2]
    d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=3)
    iu = np.triu_indices(n, 1)
    return d[:, iu[0], iu[1]].min(axis=1)


def _controllers(controller: object, N: int) -> list[UnicycleNMPC]:
    if isinstance(controller, UnicycleNMPC):
        return [controller] * N
    try:
        ctrls = list(controller)  # type: ignore[call-overload]
    except TypeError:
        raise ParameterError(
            f"controller must be a UnicycleNMPC or a sequence of them, got {type(controller).__name__}"
        ) from None
    if len(ctrls) != N:
        raise DimensionError(f"controller must be one UnicycleNMPC or {N} of them (one per agent), got {len(ctrls)}")
    for i, c in enumerate(ctrls):
        if not isinstance(c, UnicycleNMPC):
            raise ParameterError(f"controller[{i}] must be a UnicycleNMPC, got {type(c).__name__}")
        if c.T != ctrls[0].T:
            raise ParameterError(f"controller[{i}] has T = {c.T}, controller[0] has T = {ctrls[0].T}")
    return ctrls


def _leader_function(leader: object) -> Callable[[float], np.ndarray]:
    if callable(leader):
        first = np.asarray(leader(0.0), dtype=float)
        if first.shape != (3,) or not np.all(np.isfinite(first)):
            raise DimensionError(f"leader(t) must return a finite pose of shape (3,), got shape {first.shape}")
        return lambda t: np.asarray(leader(t), dtype=float)
    state = as_array("leader", leader, (3,))
    return lambda t: state


def _collision_matrix(value: object, N: int) -> np.ndarray | None:
    if isinstance(value, str):
        if value == "all":
            return np.ones((N, N)) - np.eye(N)
        if value == "communication":
            return None
        raise ParameterError(f"collision_graph must be 'all', 'communication' or an (N, N) array, got {value!r}")
    return graphs.validate_adjacency(value, "collision_graph") if np.shape(value) == (N, N) else _bad_shape(value, N)


def _bad_shape(value: object, N: int) -> np.ndarray:
    raise DimensionError(f"collision_graph must have shape ({N}, {N}), got shape {np.shape(value)}")
