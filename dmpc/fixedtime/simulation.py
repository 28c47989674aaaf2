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
implementation, thesis 5.4: 10 Hz).  At each ``t_k = k Ts`` the observer and
the controller are updated once from the measurements at ``t_k`` and the input
is held (zero-order hold) while plant and leader are integrated with substeps
``dt`` (default ``Ts / 10``).  ``scheme="explicit"`` is the forward-Euler
digital law of the thesis's Algorithms 2 and 4; ``scheme="implicit"`` computes
the held input from the implicit discretisation of the nominal error dynamics
(one exchange round with the neighbours per sample), which removes the
discretisation chattering and the explicit instability of the cubic terms.
"""

from __future__ import annotations

import abc
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..validation import as_array, positive_float
from .result import FixedTimeResult

__all__ = ["Disturbance", "FixedTimeSystem", "LeaderInput", "simulate"]

LeaderInput = Callable[[float], Any]
Disturbance = Callable[[float, np.ndarray], Any]

_SCHEMES = ("implicit", "explicit")


class FixedTimeSystem(abc.ABC):
    """Interface between a fixed-time protocol and :func:`simulate` (see module docstring)."""

    N: int
    n: int
    m: int
    observer_time: float = 0.0
    name: str = "fixed-time protocol"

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
    def control(self, t: float, x: np.ndarray, xhat: np.ndarray) -> np.ndarray:
        """Control law (single-valued selection); ``x``, ``xhat`` (N, n) -> ``u`` (N, m)."""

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

    def control_implicit(self, t: float, h: float, x: np.ndarray, xhat_next: np.ndarray, d: np.ndarray) -> np.ndarray:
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

        Returns
        -------
        numpy.ndarray, shape (N, m)
        """
        return self.control(t, x, xhat_next)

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


def _leader_rk4(system: FixedTimeSystem, t: float, h: float, x0: np.ndarray, leader_input: LeaderInput) -> np.ndarray:
    def f(tt: float, xx: np.ndarray) -> np.ndarray:
        return system.leader_rhs(tt, xx, np.asarray(leader_input(tt), dtype=float).reshape(system.m))

    k1 = f(t, x0)
    k2 = f(t + h / 2, x0 + h / 2 * k1)
    k3 = f(t + h / 2, x0 + h / 2 * k2)
    k4 = f(t + h, x0 + h * k3)
    return x0 + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _check_callable_output(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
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
    record_dt: float | None = None,
    max_rel_change: float = 0.05,
    min_dt: float = 1e-12,
    meta: dict[str, Any] | None = None,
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
        (0.1 s is the Minilab's 10 Hz).
    scheme : {"implicit", "explicit"}
        Discretisation of the set-valued and stiff terms.
    record_dt : float, optional
        Spacing of the recorded samples (default 0.01 s in continuous mode, the
        substep in sampled mode).
    max_rel_change : float, optional
        Continuous mode: largest accepted relative change per step.
    min_dt : float, optional
        Continuous mode: smallest step.
    meta : dict, optional
        Extra metadata stored in the result.

    Returns
    -------
    FixedTimeResult
        With ``meta`` holding the protocol parameters, the mode, scheme, steps,
        rejected steps and wall-clock ``runtime_s``.

    Raises
    ------
    DimensionError
        Wrong shapes of ``x0``, ``leader_x0``, ``xhat0`` or of the callables' outputs.
    ParameterError
        Non-finite initial states, non-positive ``t_final``, ``dt``,
        ``sample_period``, unknown ``scheme``.
    """
    if scheme not in _SCHEMES:
        raise ParameterError(f"scheme must be one of {_SCHEMES}, got {scheme!r}")
    N, n, m = system.N, system.n, system.m
    try:
        x0_arr = np.array(x0, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"x0 must be a numeric array of shape ({N}, {n}), got {x0!r}") from exc
    if n == 1 and x0_arr.shape == (N,):
        x0_arr = x0_arr[:, None]
    x = as_array("x0", x0_arr, (N, n)).copy()
    try:
        lx = np.array(leader_x0, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"leader_x0 must be a numeric array of shape ({n},), got {leader_x0!r}") from exc
    if n == 1 and lx.ndim == 0:
        lx = lx.reshape(1)
    xl = as_array("leader_x0", lx, (n,)).copy()
    if xhat0 is None:
        xh = system.default_xhat0(x, xl).astype(float).copy()
    else:
        try:
            xh_arr = np.array(xhat0, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"xhat0 must be a numeric array of shape ({N}, {n}), got {xhat0!r}") from exc
        if n == 1 and xh_arr.shape == (N,):
            xh_arr = xh_arr[:, None]
        xh = as_array("xhat0", xh_arr, (N, n)).copy()
    t_final = positive_float("t_final", t_final)
    if sample_period is not None:
        sample_period = positive_float("sample_period", sample_period)
    leader_input = leader_input or _zero_input(m)
    disturbance = disturbance or _zero_disturbance(N, m)
    _check_callable_output("leader_input", leader_input(0.0), (m,))
    _check_callable_output("disturbance", disturbance(0.0, x.copy()), (N, m))

    start = time.perf_counter()
    if sample_period is None:
        dt = positive_float("dt", 1e-3 if dt is None else dt)
        record_dt = positive_float("record_dt", 0.01 if record_dt is None else record_dt)
        out, stats = _run_continuous(
            system, x, xh, xl, t_final, leader_input, disturbance, dt, scheme, record_dt, max_rel_change, min_dt
        )
        mode = "continuous"
    else:
        dt = positive_float("dt", sample_period / 10 if dt is None else dt)
        out, stats = _run_sampled(system, x, xh, xl, t_final, leader_input, disturbance, dt, sample_period, scheme)
        mode = "sampled"
    runtime = time.perf_counter() - start
    info: dict[str, Any] = dict(system.describe())
    info.update(
        mode=mode,
        scheme=scheme,
        t_final=t_final,
        dt=dt,
        sample_period=sample_period,
        x0=x0_arr.tolist(),
        leader_x0=xl.tolist(),
        runtime_s=runtime,
        **stats,
    )
    if meta:
        info.update(meta)
    t_arr, xs, xls, xhs, us = out
    return FixedTimeResult(t=t_arr, x=xs, x_leader=xls, x_hat=xhs, u=us, meta=info)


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
            d = _check_callable_output("disturbance", disturbance(t, x), (N, m))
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
        if not np.all(np.isfinite(x)):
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
    return (t_arr, x_arr, xl_arr, xh_arr, u_arr), {"steps": steps, "rejected_steps": rejected}


def _run_sampled(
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
) -> tuple[tuple[np.ndarray, ...], dict[str, Any]]:
    N, m = system.N, system.m
    n_sub = max(1, int(np.ceil(sample_period / dt - 1e-9)))
    hs = sample_period / n_sub
    n_samples = int(np.floor(t_final / sample_period + 1e-9))
    ts: list[float] = []
    xs: list[np.ndarray] = []
    xls: list[np.ndarray] = []
    xhs: list[np.ndarray] = []
    us: list[np.ndarray] = []
    zero_d = np.zeros((N, m))
    diverged = False
    for k in range(n_samples):
        tk = k * sample_period
        with np.errstate(all="ignore"):
            if scheme == "implicit":
                xh_c = system.observer_correct(tk, sample_period, xh, xl)
                xh_next = system.observer_predict(tk, sample_period, xh_c)
                u = system.control_implicit(tk, sample_period, x, xh_next, zero_d)
                xh_held = xh_c
            else:
                u = system.control(tk, x, xh)
                xh_next = xh + sample_period * system.observer_rhs(tk, xh, xl)
                xh_held = xh
                if not np.all(np.isfinite(xh_next)):
                    xh_next = np.full_like(xh, np.nan)
        u = np.asarray(u, dtype=float).reshape(N, m)
        for j in range(n_sub):
            t = tk + j * hs
            ts.append(t)
            xs.append(x.copy())
            xls.append(xl.copy())
            # intersample estimate: the observer's own prediction from the last update
            xhs.append(system.observer_predict(tk, j * hs, xh_held) if j else xh_held.copy())
            us.append(u)
            if diverged:
                continue
            with np.errstate(all="ignore"):
                d = _check_callable_output("disturbance", disturbance(t, x), (N, m))
                xl = _leader_rk4(system, t, hs, xl, leader_input)
                x = system.plant_step(t, hs, x, u, d)
            if not np.all(np.isfinite(x)):
                diverged = True
        xh = xh_next
        if not np.all(np.isfinite(xh)):
            diverged = True
    ts.append(n_samples * sample_period)
    xs.append(x.copy())
    xls.append(xl.copy())
    xhs.append(xh.copy())
    us.append(us[-1] if us else zero_d)
    t_arr, x_arr, xl_arr, xh_arr, u_arr = _stack([ts, xs, xls, xhs, us])
    return (t_arr, x_arr, xl_arr, xh_arr, u_arr), {"samples": n_samples, "substeps": n_sub, "diverged": diverged}
