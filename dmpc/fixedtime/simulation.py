r"""Simulation engine for leader-follower fixed-time protocols.

How a protocol plugs in
-----------------------
A protocol subclasses :class:`FixedTimeSystem` and supplies

* ``N`` (followers), ``n`` (state size per follower and of the leader), ``m``
  (input size), ``observer_time`` (the controller switches on at ``T_o``), and
  ``describe()`` (a dict of parameters stored in the result's ``meta``);
* the *explicit* (single-valued, ``sign(0) = 0``) right-hand sides:
  ``leader_rhs(t, x0, u0) -> (n,)``, ``plant_rhs(t, x, u, d) -> (N, n)``,
  ``observer_rhs(t, xhat, x0) -> (N, n)`` and the control law
  ``control(t, x, xhat) -> (N, m)``;
* optionally the *implicit* pieces used by ``scheme="implicit"``:
  ``observer_predict(t, h, xhat)`` (the smooth drift of the observer, default
  identity), ``observer_correct(t, h, xhat, x0)`` (implicit, set-valued
  correction towards the leader measurement ``x0``, default explicit Euler),
  ``control_implicit(t, h, x, xhat_next, d)`` (the input ``u`` such that the
  error at the end of the step satisfies the implicitly discretised law, default
  ``control``) and ``plant_step(t, h, x, u, d)`` (default explicit Euler).

The flat state ``z = concat(x.ravel(), xhat.ravel(), x0)`` of size
``2 N n + n`` is available through :meth:`FixedTimeSystem.pack`,
:meth:`FixedTimeSystem.unpack` and :meth:`FixedTimeSystem.rhs` (the closed-loop
``f(t, z) -> dz``, for use with any ODE solver).

Modes
-----
``simulate(system, ..., sample_period=None)`` -- continuous time.  Each step of
size ``h <= dt`` is implicit Euler for the set-valued sign and the power terms
(``scheme="implicit"``, Acary-Brogliato: the sign multiplier is a projection onto
``[-1, 1]``, so sliding motions are reproduced without chattering) or explicit
Euler (``scheme="explicit"``).  The step is *magnitude aware*: a step whose
relative change ``max |z+ - z| / (|z| + 1)`` exceeds ``max_rel_change`` is
rejected and halved, and the step grows again by 1.5 up to ``dt``.  Large
initial states (1e4) are therefore crossed in a few hundred small steps while
the stiff cubic terms decay, and the run ends with steps of ``dt``.

``simulate(system, ..., sample_period=Ts)`` -- sampled data (digital
implementation, thesis 5.4: 10 Hz), run through the one team loop
:func:`dmpc.simulate`: every follower is an agent
(:mod:`dmpc.fixedtime.agents`) that keeps its own estimate of the
leader, broadcasts it, and at each ``t_k = k Ts`` updates it and computes its
input from its inbox only (its neighbours' estimates of step ``k``, weighted
by ``a_ij``, and the leader's state when pinned); the input is held (zero-order
hold) while a :class:`~dmpc.plants.ode.SubstepPlant` integrates the followers
with substeps ``dt`` (default ``Ts / 10``), evaluating the disturbance at every
substep, and the leader is integrated with the same RK4 substeps
(:class:`~dmpc.plants.ode.SampledODE`).  ``scheme="explicit"`` is the
forward-Euler digital law of the thesis's Algorithms 2, 4, 5 and 6;
``scheme="implicit"`` makes the observer correction implicit and computes the
held input from the implicit discretisation of the nominal error dynamics,
which removes the discretisation chattering and the explicit instability of
the cubic terms.  The implicit correction couples the followers' estimates;
the agents approach it by ``rounds`` exchanges within the sample
(:class:`~dmpc.strategies.ExchangeRounds`): round ``r`` is one Jacobi sweep,
implicit in the agent's own estimate and explicit in the neighbours' round
``r - 1`` corrections.  ``rounds=1`` (one exchange per sample, what the
thesis's robots did) degenerates near consensus into averaging: the error
contracts by the spectral radius of ``D^-1 A`` per sample and lags a moving
leader.  The default is the protocol's :attr:`FixedTimeSystem.exchange_rounds`
(3 for the linear protocols, their continuous-mode ``observer_sweeps``; 30
for the unicycle observer, whose old engine solved the coupled step exactly).
The result is recorded at the samples (``K = samples + 1``).

Non-finite values and budgets
-----------------------------
A leader input or a disturbance (of a follower whose state is finite) that is
not finite stops the run with :class:`~dmpc.errors.NonFiniteError` (naming the
agent, the time and the step), in both modes.  A state that stops being finite
is a result, not an error: the continuous run ends there (``meta["diverged"]``),
a sampled follower leaves the team.  The continuous engine has a step budget,
``max_steps`` integrator steps (accepted and rejected; default
``DEFAULT_STEP_FACTOR * ceil(t_final / dt) + DEFAULT_STEP_SLACK``), and both
modes take a wall-clock budget ``max_wall_s`` (checked between integrator
steps, or between samples); exceeding either raises
:class:`~dmpc.errors.BudgetExceeded`, so a stall (steps of ``min_dt``) is an
error after a bounded time rather than a hang.

Local interface (what the sampled-data agents call, on one follower's row)
--------------------------------------------------------------------------
``observer_gains() -> (rho (n,), sigma (n,))``, ``observer_rate(xhat, y)`` (the
observer's right-hand side from the local disagreement ``y``),
``observer_predict``, ``control(t, x, xhat, rows)``,
``control_implicit(t, h, x, xhat_next, d, rows)`` (``rows`` selects the
followers' gains), ``plant_step``, ``leader_rhs``; the engine also asks
:meth:`FixedTimeSystem.communication` (graph and pinning) and
:meth:`FixedTimeSystem.sampled_controller` (the agents' controller).
"""

from __future__ import annotations

import abc
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..errors import BudgetExceeded, NonFiniteError, ParameterError, ParameterTypeError
from ..plants.ode import SampledODE, SubstepPlant, rk4_step, substeps_of
from ..validation import as_array, choice, numbers, positive_float, positive_int
from .explicit_limit import check_explicit_observer
from .result import FixedTimeResult

__all__ = [
    "DEFAULT_STEP_FACTOR",
    "DEFAULT_STEP_SLACK",
    "Disturbance",
    "FixedTimeSystem",
    "LeaderInput",
    "Rows",
    "default_max_steps",
    "simulate",
]

LeaderInput = Callable[[float], Any]
Disturbance = Callable[[float, np.ndarray], Any]
#: Which followers' rows (gains) a vectorised law evaluates: a slice or an index array.
Rows = slice | Sequence[int] | np.ndarray
_ALL = slice(None)

_SCHEMES = ("implicit", "explicit")

#: Default step budget of the continuous engine: this many times the steps of size ``dt`` the horizon needs, ...
DEFAULT_STEP_FACTOR = 20
#: ... plus this many (the small steps that cross large initial states).
DEFAULT_STEP_SLACK = 100_000


#: Most steps (or recorded samples) of one run: a longer one is refused before it starts.
MAX_SAMPLES = 10**8


def default_max_steps(t_final: float, dt: float) -> int:
    """Return the continuous engine's default step budget for horizon ``t_final`` and largest step ``dt``.

    Parameters
    ----------
    t_final, dt : float
        Horizon and largest step, seconds (both > 0).

    Returns
    -------
    int
        ``DEFAULT_STEP_FACTOR * ceil(t_final / dt) + DEFAULT_STEP_SLACK`` integrator steps.
    """
    return DEFAULT_STEP_FACTOR * math.ceil(t_final / dt) + DEFAULT_STEP_SLACK


class FixedTimeSystem(abc.ABC):
    """Interface between a fixed-time protocol and :func:`simulate` (see module docstring)."""

    N: int
    n: int
    m: int
    observer_time: float = 0.0
    name: str = "fixed-time protocol"
    #: Exchange rounds per sample of the sampled-data agents' implicit observer (``simulate(rounds=None)``).
    exchange_rounds: int = 1

    # --------------------------------------------------------- explicit parts
    @abc.abstractmethod
    def leader_rhs(self, t: float, x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
        """Leader dynamics ``x0' = F(x0, u0)``; ``x0`` (n,), ``u0`` (m,) -> (n,)."""

    @abc.abstractmethod
    def plant_rhs(self, t: float, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Follower dynamics; ``x`` (N, n), ``u`` and ``d`` (N, m) -> (N, n)."""

    @abc.abstractmethod
    def observer_rhs(self, t: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """Distributed observer right-hand side; ``xhat`` (N, n), ``x0`` (n,) -> (N, n)."""

    @abc.abstractmethod
    def control(self, t: float, x: np.ndarray, xhat: np.ndarray, rows: Rows = _ALL) -> np.ndarray:
        """Control law (single-valued selection); ``x``, ``xhat`` (rows, n) -> ``u`` (rows, m).

        ``rows`` selects the followers whose gains apply (all by default; one row for an agent).
        """

    # --------------------------------------------------------- implicit parts
    def observer_predict(self, t: float, h: float, xhat: np.ndarray) -> np.ndarray:
        """Smooth drift of the observer over ``h`` (default: none).

        Parameters
        ----------
        t : float
            Start of the step, seconds.
        h : float
            Step, seconds.
        xhat : numpy.ndarray, shape (N, n)
            Estimates at ``t``.

        Returns
        -------
        numpy.ndarray, shape (N, n)
        """
        return xhat

    def observer_correct(self, t: float, h: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """Implicit correction of the estimates towards the leader measurement ``x0``.

        Default: explicit Euler of :meth:`observer_rhs` (no implicit treatment).

        Parameters
        ----------
        t : float
            Time of the measurement ``x0``, seconds.
        h : float
            Step, seconds.
        xhat : numpy.ndarray, shape (N, n)
            Predicted estimates.
        x0 : numpy.ndarray, shape (n,)
            Leader state used by the pinned followers.

        Returns
        -------
        numpy.ndarray, shape (N, n)
        """
        return xhat + h * self.observer_rhs(t, xhat, x0)

    def control_implicit(
        self, t: float, h: float, x: np.ndarray, xhat_next: np.ndarray, d: np.ndarray, rows: Rows = _ALL
    ) -> np.ndarray:
        """Input held over ``[t, t + h)`` from the implicitly discretised law.

        Parameters
        ----------
        t : float
            Start of the step, seconds.
        h : float
            Step, seconds.
        x : numpy.ndarray, shape (N, n)
            Follower states at ``t``.
        xhat_next : numpy.ndarray, shape (N, n)
            Estimates at ``t + h``.
        d : numpy.ndarray, shape (N, m)
            Disturbance used in the prediction (zero in sampled mode: unknown).
        rows : slice or sequence of int, optional
            Followers whose gains apply (all by default).

        Returns
        -------
        numpy.ndarray, shape (N, m)
        """
        return self.control(t, x, xhat_next, rows)

    def plant_step(self, t: float, h: float, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Advance the followers over ``h`` with ``u`` and ``d`` held (default explicit Euler).

        Returns
        -------
        numpy.ndarray, shape (N, n)
        """
        return x + h * self.plant_rhs(t, x, u, d)

    def default_xhat0(self, x0: np.ndarray, leader_x0: np.ndarray) -> np.ndarray:
        """Return the initial estimates used when none are given: each follower's own state.

        Parameters
        ----------
        x0 : numpy.ndarray, shape (N, n)
            Follower initial states.
        leader_x0 : numpy.ndarray, shape (n,)
            Leader initial state (not used: estimation starts uninformed).

        Returns
        -------
        numpy.ndarray, shape (N, n)
        """
        return np.array(x0, dtype=float, copy=True)

    def describe(self) -> dict[str, Any]:
        """Parameters of the protocol for the result metadata."""
        return {"protocol": self.name, "observer_time": self.observer_time}

    # --------------------------------------------------------- sampled-data agents
    def communication(self) -> tuple[np.ndarray, np.ndarray]:
        """Follower adjacency ``a_ij`` (N, N) and leader pinning ``b_i`` (N,) (default: ``self.net``)."""
        net = getattr(self, "net", None)
        if net is None:
            raise ParameterError(f"{type(self).__name__} has no network (net) for its sampled-data agents")
        return np.array(net.A), np.array(net.b)

    def sampled_controller(self, T: float, scheme: str, xhat0: np.ndarray | None = None) -> Any:
        """Return the controller of the sampled-data agents (:mod:`dmpc.fixedtime.agents`), period ``T``.

        Parameters
        ----------
        T : float
            Sample period, seconds.
        scheme : {"implicit", "explicit"}
            Digital law.
        xhat0 : numpy.ndarray, shape (N, n), optional
            Initial estimates (row ``i`` is agent ``i``'s); default each agent's own state.
        """
        from .agents import LinearFixedTimeAgent

        return LinearFixedTimeAgent(self, T, scheme, xhat0=xhat0)

    # --------------------------------------------------------------- flat API
    def pack(self, x: np.ndarray, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """Flatten ``(x (N, n), xhat (N, n), x0 (n,))`` into ``z`` of size ``2 N n + n``."""
        return np.concatenate([np.ravel(x), np.ravel(xhat), np.ravel(x0)])

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Inverse of :meth:`pack`: return ``(x, xhat, x0)``."""
        k = self.N * self.n
        return z[:k].reshape(self.N, self.n), z[k : 2 * k].reshape(self.N, self.n), z[2 * k :]

    def rhs(self, t: float, z: np.ndarray, leader_input: LeaderInput, disturbance: Disturbance) -> np.ndarray:
        """Closed-loop right-hand side ``f(t, z) -> dz`` (single-valued selection).

        Parameters
        ----------
        t : float
            Time, seconds.
        z : numpy.ndarray, shape (2 N n + n,)
            Flat state, see :meth:`pack`.
        leader_input : callable
            ``leader_input(t) -> (m,)``.
        disturbance : callable
            ``disturbance(t, x (N, n)) -> (N, m)``.

        Returns
        -------
        numpy.ndarray, shape (2 N n + n,)
        """
        x, xhat, x0 = self.unpack(np.asarray(z, dtype=float))
        u0 = np.asarray(leader_input(t), dtype=float).reshape(self.m)
        d = np.asarray(disturbance(t, x), dtype=float).reshape(self.N, self.m)
        u = self.control(t, x, xhat)
        return self.pack(self.plant_rhs(t, x, u, d), self.observer_rhs(t, xhat, x0), self.leader_rhs(t, x0, u0))


def _zero_input(m: int) -> LeaderInput:
    return lambda t: np.zeros(m)


def _zero_disturbance(n_agents: int, m: int) -> Disturbance:
    return lambda t, x: np.zeros((n_agents, m))


def _leader_field(system: FixedTimeSystem, leader_input: LeaderInput) -> Callable[[float, np.ndarray], np.ndarray]:
    """Return the leader's vector field ``t, x0 -> F(x0, u0(t))``."""

    def f(tt: float, xx: np.ndarray) -> np.ndarray:
        return system.leader_rhs(tt, xx, np.asarray(leader_input(tt), dtype=float).reshape(system.m))

    return f


def _checked_leader_input(leader_input: LeaderInput, m: int, step_of: Callable[[float], int]) -> LeaderInput:
    """Wrap ``leader_input`` so that a value of the wrong shape or not finite raises a named error.

    ``step_of(t)`` gives the step reported by :class:`~dmpc.errors.NonFiniteError`.
    """

    def u0(t: float) -> np.ndarray:
        value = _check_callable_output("leader_input", leader_input(t), (m,))
        if not np.all(np.isfinite(value)):
            k = step_of(t)
            raise NonFiniteError(f"leader_input(t) is not finite at t = {t:.9g} s (step {k}): got {value.tolist()}; "
                                 "the run stopped", step=k)  # fmt: skip
        return value

    return u0


def _checked_disturbance(disturbance: Disturbance, N: int, m: int, step_of: Callable[[float], int]) -> Disturbance:
    """Wrap ``disturbance`` so that a value of the wrong shape, or not finite for a finite state, raises.

    A follower whose state is already not finite has diverged (a result, not an error): its row is not checked.
    """

    def d(t: float, x: np.ndarray) -> np.ndarray:
        value = _check_callable_output("disturbance", disturbance(t, x), (N, m))
        bad = np.flatnonzero(~np.isfinite(value).all(axis=1) & np.isfinite(np.reshape(x, (N, -1))).all(axis=1))
        if bad.size:
            i, k = int(bad[0]), step_of(t)
            raise NonFiniteError(f"disturbance(t, x) of agent {i} is not finite at t = {t:.9g} s (step {k}): got "
                                 f"{value[i].tolist()}; the run stopped", agent=i, step=k)  # fmt: skip
        return value

    return d


def _leader_rk4(system: FixedTimeSystem, t: float, h: float, x0: np.ndarray, leader_input: LeaderInput) -> np.ndarray:
    return rk4_step(_leader_field(system, leader_input), t, h, x0)


def _check_callable_output(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = numbers(f"{name}(...)", value, str(shape))
    if arr.shape != shape:
        try:
            arr = np.broadcast_to(arr, shape).astype(float)
        except ValueError:
            raise ParameterError(f"{name} must return an array of shape {shape}, got shape {arr.shape}") from None
    return arr


def simulate(
    system: FixedTimeSystem,
    x0: object,
    leader_x0: object,
    t_final: float,
    leader_input: LeaderInput | None = None,
    disturbance: Disturbance | None = None,
    xhat0: object | None = None,
    dt: float | None = None,
    sample_period: float | None = None,
    scheme: str = "implicit",
    rounds: int | None = None,
    record_dt: float | None = None,
    max_rel_change: float = 0.05,
    min_dt: float = 1e-12,
    meta: dict[str, Any] | None = None,
    max_steps: int | None = None,
    max_wall_s: float | None = None,
) -> FixedTimeResult:
    """Simulate a leader-follower system in continuous time or with sampled-data control.

    Parameters
    ----------
    system : FixedTimeSystem
        The protocol (network, observer, controller).
    x0 : array_like, shape (N, n)
        Follower initial states (a length-``N`` vector is accepted when ``n = 1``).
    leader_x0 : array_like, shape (n,)
        Leader initial state.
    t_final : float
        Horizon, seconds.
    leader_input : callable, optional
        ``leader_input(t) -> (m,)``; default zero.
    disturbance : callable, optional
        ``disturbance(t, x) -> (N, m)`` with ``x`` the followers' states (N, n);
        default zero.
    xhat0 : array_like, shape (N, n), optional
        Initial estimates; default :meth:`FixedTimeSystem.default_xhat0` (each
        follower starts from its own state, not the leader's).
    dt : float, optional
        Continuous mode: largest step (default 1e-3 s).  Sampled mode: plant
        substep (default ``sample_period / 10``).
    sample_period : float, optional
        ``None`` for continuous time; otherwise the controller/observer period
        (0.1 s is the Minilab's 10 Hz): the followers run as agents in
        :func:`dmpc.simulate` (see the module docstring).
    scheme : {"implicit", "explicit"}
        Discretisation of the set-valued and stiff terms.
    rounds : int, optional
        Sampled mode: exchange rounds between the agents within one sample
        (:class:`~dmpc.strategies.ExchangeRounds`, ``>= 1``); ``1`` is the
        one-exchange digital law.  Default: ``system.exchange_rounds`` with
        ``scheme="implicit"``, 1 with ``"explicit"`` (forward Euler reads only
        the values of ``t_k``: more rounds change nothing).  Giving it in the
        continuous mode is an error.
    record_dt : float, optional
        Continuous mode: spacing of the recorded samples (default 0.01 s).  A
        sampled run is recorded at its samples; giving ``record_dt`` there is an error.
    max_rel_change : float, optional
        Continuous mode: largest accepted relative change per step (> 0).
    min_dt : float, optional
        Continuous mode: smallest step, ``0 < min_dt <= dt``; a step of ``min_dt``
        is accepted whatever its change.
    meta : dict, optional
        Extra metadata stored in the result.
    max_steps : int, optional
        Continuous mode: budget of integrator steps, accepted and rejected
        (default :func:`default_max_steps`, ``20 ceil(t_final / dt) + 100000``).
        A sampled run has a fixed number of samples; giving it there is an error.
    max_wall_s : float, optional
        Wall-clock budget of the run, seconds (default none), checked between
        integrator steps (continuous) or samples (sampled).

    Returns
    -------
    FixedTimeResult
        ``K`` samples (``floor(t_final / record_dt) + 1`` continuous,
        ``floor(t_final / sample_period) + 1`` sampled), ``u`` of ``K - 1`` rows;
        ``meta`` holds the protocol parameters, the mode, scheme, ``rounds``
        (``None`` in continuous time), integrator steps and rejected steps
        (continuous) or samples and substeps (sampled), ``diverged`` (a state
        stopped being finite), the budgets ``max_steps`` and ``max_wall_s``, and
        the wall-clock ``runtime_s``.

    Raises
    ------
    DimensionError
        Wrong shapes of ``x0``, ``leader_x0``, ``xhat0`` or of the callables' outputs.
    ParameterError
        Non-finite initial states, non-positive ``t_final``, ``dt``,
        ``sample_period``, ``max_rel_change``, ``min_dt`` (or ``min_dt > dt``),
        ``max_wall_s``, unknown ``scheme``, ``record_dt`` or ``max_steps`` with
        ``sample_period``, ``rounds`` not a positive integer or given without
        ``sample_period``, ``max_steps`` not a positive integer; ``scheme="explicit"``
        with a ``sample_period`` at which the explicit observer step expands every
        nonzero estimation error, ``T^2 lambda_min(L+B)^2 rho_k sigma_k > 1``
        (:func:`~dmpc.fixedtime.explicit_limit.check_explicit_observer`).
    NonFiniteError
        ``leader_input`` returned a value that is not finite, or ``disturbance``
        one for a follower whose state is finite (the error names the agent,
        the time and the step).
    BudgetExceeded
        The run took more than ``max_steps`` integrator steps or ``max_wall_s``
        seconds of wall-clock time.
    """
    choice("scheme", scheme, _SCHEMES)
    for name, fn in (("leader_input", leader_input), ("disturbance", disturbance)):
        if fn is not None and not callable(fn):
            raise ParameterTypeError(f"{name} must be a callable (or None), got {fn!r}")
    N, n, m = system.N, system.n, system.m
    x0_arr = numbers("x0", x0, f"({N}, {n})")
    if n == 1 and x0_arr.shape == (N,):
        x0_arr = x0_arr[:, None]
    x = as_array("x0", x0_arr, (N, n)).copy()
    lx = numbers("leader_x0", leader_x0, f"({n},)")
    if n == 1 and lx.ndim == 0:
        lx = lx.reshape(1)
    xl = as_array("leader_x0", lx, (n,)).copy()
    if xhat0 is None:
        xh = system.default_xhat0(x, xl).astype(float).copy()
    else:
        xh_arr = numbers("xhat0", xhat0, f"({N}, {n})")
        if n == 1 and xh_arr.shape == (N,):
            xh_arr = xh_arr[:, None]
        xh = as_array("xhat0", xh_arr, (N, n)).copy()
    t_final = positive_float("t_final", t_final)
    if sample_period is not None:
        sample_period = positive_float("sample_period", sample_period)
    if max_wall_s is not None:
        max_wall_s = positive_float("max_wall_s", max_wall_s)
    clock = _Clock(sample_period)
    leader_input = _checked_leader_input(leader_input or _zero_input(m), m, clock.step_of)
    disturbance = _checked_disturbance(disturbance or _zero_disturbance(N, m), N, m, clock.step_of)
    leader_input(0.0)
    disturbance(0.0, x.copy())

    if sample_period is not None and record_dt is not None:
        raise ParameterError(
            f"record_dt applies to the continuous mode; a sampled run is recorded at its samples "
            f"(sample_period = {sample_period:g} s), got record_dt = {record_dt!r}"
        )
    if sample_period is None and rounds is not None:
        raise ParameterError(f"rounds applies to the sampled mode (agents exchanging within a sample); the "
                             f"continuous engine solves the observer step itself, got rounds = {rounds!r}")  # fmt: skip
    if sample_period is not None and max_steps is not None:
        raise ParameterError(f"max_steps applies to the continuous mode (adaptive steps); a sampled run has "
                             f"floor(t_final / sample_period) samples, got max_steps = {max_steps!r}")  # fmt: skip
    if sample_period is not None:
        if t_final / sample_period > MAX_SAMPLES:
            raise ParameterError(f"t_final = {t_final:g} s is more than {MAX_SAMPLES:g} samples of {sample_period:g} s")
        default = int(system.exchange_rounds) if scheme == "implicit" else 1
        rounds = positive_int("rounds", default if rounds is None else rounds)
    if sample_period is None:
        dt = positive_float("dt", 1e-3 if dt is None else dt)
        record_dt = positive_float("record_dt", 0.01 if record_dt is None else record_dt)
        if t_final / record_dt > MAX_SAMPLES or t_final / dt > MAX_SAMPLES:
            raise ParameterError(f"t_final = {t_final:g} s with dt = {dt:g} s and record_dt = {record_dt:g} s is more "
                                 f"than {MAX_SAMPLES:g} steps or samples")  # fmt: skip
        max_rel_change = positive_float("max_rel_change", max_rel_change)
        min_dt = positive_float("min_dt", min_dt)
        if min_dt > dt:
            raise ParameterError(f"min_dt must be <= dt = {dt:g} s, got min_dt = {min_dt:g}")
        max_steps = positive_int("max_steps", default_max_steps(t_final, dt) if max_steps is None else max_steps)
    start = time.perf_counter()
    budget = _Budget(start, max_steps, max_wall_s, t_final)
    if sample_period is None:
        out, stats = _run_continuous(system, x, xh, xl, t_final, leader_input, disturbance, dt, scheme, record_dt,
                                     max_rel_change, min_dt, budget, clock)  # fmt: skip
        mode = "continuous"
        res = None
    else:
        dt = positive_float("dt", sample_period / 10 if dt is None else dt)
        res, stats = _sampled_team(system, x, xh, xl, t_final, leader_input, disturbance, dt, sample_period, scheme,
                                   int(rounds), budget)  # fmt: skip
        mode = "sampled"
    runtime = time.perf_counter() - start
    info: dict[str, Any] = dict(system.describe())
    info.update(
        mode=mode,
        scheme=scheme,
        rounds=rounds,
        t_final=t_final,
        dt=dt,
        sample_period=sample_period,
        x0=x0_arr.tolist(),
        leader_x0=xl.tolist(),
        max_steps=max_steps,
        max_wall_s=max_wall_s,
        runtime_s=runtime,
        **stats,
    )
    if meta:
        info.update(meta)
    if res is not None:
        res.meta.update(info)
        return res
    t_arr, xs, xls, xhs, us = out
    # the input row recorded with the final sample duplicates the last one: u has K - 1 rows
    return FixedTimeResult.from_ode(t_arr, xs, xls, xhs, us[: t_arr.shape[0] - 1], info)


class _Clock:
    """The step reported with a non-finite value: the integrator step (continuous) or the sample (sampled)."""

    def __init__(self, sample_period: float | None):
        self.sample_period = sample_period
        self.step = 0  # the continuous engine's current integrator step

    def step_of(self, t: float) -> int:
        if self.sample_period is None:
            return self.step
        return math.floor(t / self.sample_period + 1e-9)


class _Budget:
    """Step and wall-clock budget of one run; :meth:`check` raises :class:`BudgetExceeded` once it is spent."""

    def __init__(self, start: float, max_steps: int | None, max_wall_s: float | None, t_final: float):
        self.start, self.max_steps, self.max_wall_s, self.t_final = start, max_steps, max_wall_s, t_final

    def check(self, t: float, used: int, where: str) -> None:
        """Raise if ``used`` steps exceed the step budget or the wall-clock budget is spent, at time ``t``."""
        if self.max_steps is not None and used >= self.max_steps:
            raise BudgetExceeded(f"the fixed-time engine used its budget of max_steps = {self.max_steps} integrator "
                                 f"steps at t = {t:.9g} s of t_final = {self.t_final:g} s ({where}); a stall: raise "
                                 "max_steps, or look for stiff or exploding terms in the system")  # fmt: skip
        if self.max_wall_s is not None:
            elapsed = time.perf_counter() - self.start
            if elapsed > self.max_wall_s:
                raise BudgetExceeded(f"the fixed-time engine used its wall-clock budget of max_wall_s = "
                                     f"{self.max_wall_s:g} s ({elapsed:.3g} s) at t = {t:.9g} s of t_final = "
                                     f"{self.t_final:g} s ({where})")  # fmt: skip


def _stack(rec: list[list[np.ndarray]]) -> tuple[np.ndarray, ...]:
    return tuple(np.array(r) for r in rec)


def _run_continuous(
    system: FixedTimeSystem,
    x: np.ndarray,
    xh: np.ndarray,
    xl: np.ndarray,
    t_final: float,
    leader_input: LeaderInput,
    disturbance: Disturbance,
    dt: float,
    scheme: str,
    record_dt: float,
    max_rel_change: float,
    min_dt: float,
    budget: _Budget,
    clock: _Clock,
) -> tuple[tuple[np.ndarray, ...], dict[str, Any]]:
    N, m = system.N, system.m
    n_rec = int(np.floor(t_final / record_dt + 1e-9))
    rec_times = np.arange(n_rec + 1) * record_dt
    events = sorted({float(system.observer_time)} - {0.0}) if 0 < system.observer_time < t_final else []
    ts: list[float] = []
    xs: list[np.ndarray] = []
    xls: list[np.ndarray] = []
    xhs: list[np.ndarray] = []
    us: list[np.ndarray] = []
    t = 0.0
    h = dt
    k_rec = 0
    steps = rejected = 0
    u = np.zeros((N, m))
    implicit = scheme == "implicit"
    pending_u = False
    diverged = False
    while t < t_final - 1e-12:
        # never step over a record time or the controller switching time
        nxt = rec_times[k_rec] if k_rec < rec_times.size else t_final
        for ev in events:
            if ev > t + 1e-12:
                nxt = min(nxt, ev)
        if nxt <= t + 1e-12:
            # record current state
            ts.append(t)
            xs.append(x.copy())
            xls.append(xl.copy())
            xhs.append(xh.copy())
            pending_u = True  # the input of the next step is recorded with this sample
            k_rec += 1
            continue
        h_try = min(h, nxt - t, t_final - t)
        while True:
            budget.check(t, steps + rejected, f"{steps} steps accepted, {rejected} rejected, step {h_try:.3g} s, "
                         f"min_dt = {min_dt:g} s")  # fmt: skip
            clock.step = steps
            d = disturbance(t, x)
            xl_new = _leader_rk4(system, t, h_try, xl, leader_input)
            if implicit:
                xh_new = system.observer_correct(t + h_try, h_try, system.observer_predict(t, h_try, xh), xl_new)
                u = system.control_implicit(t, h_try, x, xh_new, d)
            else:
                xh_new = xh + h_try * system.observer_rhs(t, xh, xl)
                u = system.control(t, x, xh)
            x_new = system.plant_step(t, h_try, x, u, d)
            old = np.concatenate([x.ravel(), xh.ravel()])
            new = np.concatenate([x_new.ravel(), xh_new.ravel()])
            with np.errstate(invalid="ignore", over="ignore"):
                rel = np.max(np.abs(new - old) / (np.abs(old) + 1.0)) if np.all(np.isfinite(new)) else np.inf
            if rel <= max_rel_change or h_try <= min_dt:
                break
            rejected += 1
            h_try = max(h_try * max(0.1, min(0.5, 0.8 * max_rel_change / rel)), min_dt)
        steps += 1
        if pending_u:
            us.append(np.asarray(u, dtype=float).reshape(N, m))
            pending_u = False
        t += h_try
        x, xh, xl = x_new, xh_new, xl_new
        grow = 1.5 if rel <= 0 or not np.isfinite(rel) else min(1.5, 0.8 * max_rel_change / max(rel, 1e-300))
        h = min(dt, max(h_try, h_try * grow) if h_try < h * 0.999 else h * max(grow, 0.2))
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(xh)) and np.all(np.isfinite(xl))):
            diverged = True  # a state stopped being finite: the run ends here (the rest of the record repeats it)
            break
    if pending_u:
        us.append(np.asarray(u, dtype=float).reshape(N, m))
    while len(ts) < rec_times.size:  # final sample (and fill if diverged)
        ts.append(rec_times[len(ts)])
        xs.append(x.copy())
        xls.append(xl.copy())
        xhs.append(xh.copy())
        us.append(np.asarray(u, dtype=float).reshape(N, m))
    t_arr, x_arr, xl_arr, xh_arr, u_arr = _stack([ts, xs, xls, xhs, us])
    return (t_arr, x_arr, xl_arr, xh_arr, u_arr), {"steps": steps, "rejected_steps": rejected, "diverged": diverged}


def _sampled_team(
    system: FixedTimeSystem,
    x: np.ndarray,
    xh: np.ndarray,
    xl: np.ndarray,
    t_final: float,
    leader_input: LeaderInput,
    disturbance: Disturbance,
    dt: float,
    sample_period: float,
    scheme: str,
    rounds: int,
    budget: _Budget,
) -> tuple[FixedTimeResult, dict[str, Any]]:
    """Run the followers as sampled-data agents in :func:`dmpc.simulate`, ``rounds`` exchanges per sample."""
    from ..options import TeamOptions
    from ..scheduler import simulate as team_simulate
    from ..strategies import ExchangeRounds

    n_samples = int(np.floor(t_final / sample_period + 1e-9))
    if n_samples < 1:
        raise ParameterError(f"t_final = {t_final:g} s is shorter than one sample period ({sample_period:g} s)")
    adjacency, pinning = system.communication()
    leader = SampledODE(_leader_field(system, leader_input), xl, sample_period, dt)
    plant = SubstepPlant(system.plant_step, system.n, system.m, dt, disturbance, name=f"{type(system).__name__} plant")
    # Checked here, before the agents (which check their own T the same way), so the error names sample_period.
    gains = getattr(getattr(system, "p", system), "observer_gains", None)
    if scheme == "explicit" and callable(gains):  # a tracker has no observer: nothing to check
        h_mat = np.diag(adjacency.sum(axis=1) + pinning) - adjacency
        check_explicit_observer(h_mat, *gains(), sample_period)
    controller = system.sampled_controller(sample_period, scheme, xh)

    def wall_budget(k: int, agent: Any, decision: Any) -> None:
        budget.check(k * sample_period, 0, f"sample {k} of {n_samples}")

    hooks = [wall_budget] if budget.max_wall_s is not None else []
    # A diverging digital law is a result, not an error: a follower whose state stops being finite leaves the
    # team (NaN record), a non-finite input is replaced by a zero one (fallback); meta["diverged"] says so.
    options = TeamOptions(leader=leader, pinning=pinning, leader_preview=False, weighted=True, plant=plant,
                          on_nonfinite="exclude", fallback_warning=1.0)  # fmt: skip
    res = team_simulate(controller, adjacency, x, n_samples, options, progress=False, strategy=ExchangeRounds(rounds),
                        hooks=hooks)  # fmt: skip
    diverged = not (np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.x_hat)))
    return res, {"samples": n_samples, "substeps": substeps_of(sample_period, dt), "diverged": diverged}
