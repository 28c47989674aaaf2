"""The entry point: :func:`simulate` runs a team, on the engine that fits (SPEC section 4, 8.2).

A run is prepared (:func:`prepare_run`: its options checked, its team built), run on the per-agent loop
(:class:`~dmpc.loop.Scheduler`) or on the array engine (:func:`dmpc.engine.run_arrays`) by
:func:`run_prepared`, and finished into its result (:func:`finish_run`).  :func:`dmpc.studies.simulate_batch`
prepares many runs and runs them as one batch.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .controllers.contract import Controller
from .errors import (
    FallbackWarning,
    ParameterError,
    ParameterTypeError,
)
from .loop import Hook, Scheduler, check_hooks
from .options import MAX_STEPS, TeamOptions, merge_legacy
from .record import run_meta, team_result
from .results import SimulationResult
from .strategies import Batched, TeamStrategy
from .team import Team, build_team, initial_states
from .transports.inprocess import Channel, InProcessBus
from .validation import flag, positive_float, positive_int

__all__ = ["PreparedRun", "finish_run", "prepare_run", "run_prepared", "simulate", "warn_fallbacks"]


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
        How the decisions of one step are computed: each agent alone (``"per-agent"``, the default), or
        ``"batched"``: the agents sharing one controller in one call (:class:`~dmpc.strategies.Batched`;
        for one shared CondensedMPC with no ``solver=`` named, the QPs go to :class:`solvers.BatchedQP`,
        configured by ``solver_settings``, and the array engine may run it).  ``solver="batched"`` is
        the deprecated spelling of ``strategy="batched"`` (a :class:`DeprecationWarning` says so).
    hooks : sequence of callable, optional
        ``hook(step, agent, decision)`` after every decision (e.g.
        :class:`dmpc.bench.QPCapture`).
    engine : {"agents", "arrays"}, optional
        ``"agents"``: the per-agent loop (:class:`Scheduler`, the reference
        semantics and what the runtime's processes run); ``"arrays"``: the
        array engine (:mod:`dmpc.engine`: the team's states, plans and
        messages as arrays, every stage of a step one array operation), which
        refuses a team it cannot run with a :class:`~dmpc.errors.ParameterError`
        naming why.  ``None`` (default) chooses the array engine for teams it
        can run whose solves are exact in both engines (unconstrained
        controllers, no solver named, ``strategy="batched"``, ``solver="daqp"``;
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
        Built with ``options`` (for ``strategy="batched"``: without the ``solver_settings``, which are
        the ``Batched`` strategy's).
    steps : int
    options : TeamOptions
        The team options given (the deprecated ``solver="batched"`` read as ``strategy="batched"``:
        ``solver=None``).
    strategy : TeamStrategy or None
        The strategy of the per-agent loop (``Batched`` for ``strategy="batched"``).
    given_strategy : object
        The ``strategy=`` given (``None`` when none was; ``"batched"`` for the deprecated
        ``solver="batched"``).
    channel : Channel or None
    hooks : list of callable
    progress : bool or None
    label : str
    seed : int or None
    max_wall_s : float or None
    batched : bool
        ``strategy="batched"`` without a ``solver=``: the ``solver_settings`` are :class:`solvers.BatchedQP`'s,
        and the array engine may run the team.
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
    batched: bool = False

    @property
    def solver(self) -> str | None:
        """The QP backend the run's metadata names: ``"batched"`` (:class:`solvers.BatchedQP`) for a batched run."""
        return "batched" if self.batched else self.options.solver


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
    hooks = check_hooks(hooks)
    if seed is not None:
        seed = positive_int("seed", seed, minimum=0)
    options, given = _batched_spelling(options, strategy)
    team_options, strategy, batched = options, given, False
    if isinstance(given, str) and given == "batched" and options.solver is None:
        strategy, batched = Batched(**(options.solver_settings or {})), True
        team_options = options.replace(solver_settings=None)
    team = build_team(controllers, topology, x0, team_options)
    return PreparedRun(team, steps, options, strategy, given, channel, hooks, progress, label, seed, max_wall_s,
                       batched)  # fmt: skip


def _batched_spelling(options: TeamOptions, strategy: Any) -> tuple[TeamOptions, Any]:
    """Read the deprecated ``solver="batched"`` as ``strategy="batched"`` (with a :class:`DeprecationWarning`)."""
    if options.solver != "batched":
        return options, strategy
    if strategy is not None:
        raise ParameterError("solver='batched' (the deprecated spelling of strategy='batched') selects the Batched "
                             "strategy; do not pass strategy= as well")  # fmt: skip
    warnings.warn("solver='batched' is deprecated: pass strategy='batched' (solver= names a QP backend; the "
                  "solver_settings stay those of the batched solve)", DeprecationWarning, stacklevel=4)  # fmt: skip
    return options.replace(solver=None), "batched"


def run_prepared(runs: Sequence[PreparedRun], engine: str | None = None) -> list[SimulationResult]:
    """Run prepared runs on the engine :func:`dmpc.engine.choose_engine` picks; return their results in order.

    Several runs (:func:`dmpc.studies.simulate_batch`) share controllers, topology and options; on the
    array engine they are stepped together as one batch, on the per-agent loop one after the other.
    """
    from .engine import choose_engine, run_arrays

    first = runs[0]
    chosen = choose_engine(engine, first.team, strategy=first.given_strategy, hooks=first.hooks,
                           solver=first.options.solver, solver_settings=first.options.solver_settings)  # fmt: skip
    starts = [initial_states(r.team) for r in runs]
    if chosen == "arrays":
        leaders = {id(r.options.leader) for r in runs}
        outcomes = run_arrays([r.team for r in runs], [r.channel for r in runs], first.steps, first.options,
                              strategy="batched" if first.batched else None, shared_leader=len(leaders) == 1,
                              progress=first.progress, label=first.label if len(runs) == 1 else "simulate_batch",
                              max_wall_s=first.max_wall_s)  # fmt: skip
        done = [(o.arrays, o.excluded, o.strategy, o.transport, r.solver) for o, r in zip(outcomes, runs)]
    else:
        done = []
        for r in runs:
            bus = InProcessBus(r.channel, N=r.team.N)
            sched = Scheduler(r.team, bus, strategy=r.strategy, hooks=r.hooks)
            sched.run(r.steps, r.progress, r.label, max_wall_s=r.max_wall_s)
            solver = "batched" if isinstance(sched.strategy, Batched) else r.solver
            done.append((sched.record.arrays(), sched.excluded, sched.strategy.describe(), bus.describe(), solver))
    out = []
    for r, x_start, (arrays, excluded, described, transport, solver) in zip(runs, starts, done):
        out.append(finish_run(r.team, r.steps, arrays, r.options, engine=chosen, strategy=described,
                              transport=transport, excluded=excluded, x0=x_start, label=r.label, solver=solver,
                              channel=r.channel, seed=r.seed))  # fmt: skip
    return out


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
