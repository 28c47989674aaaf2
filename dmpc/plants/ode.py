"""Plants and signals integrated with substeps inside each step of the loop.

- :class:`SubstepPlant`: a team plant that advances every agent over one loop
  step with ``n`` substeps of a step function ``step(t, h, X, U, D)``, the inputs
  held (zero-order hold) and a disturbance ``d(t, X)`` of the whole team sampled
  at every substep (how the fixed-time comparators' sampled-data mode runs its
  followers between the 10 Hz samples);
- :class:`SampledODE`: ``x' = f(t, x)`` integrated with classical RK4 substeps and
  read at the sample times, a callable ``t -> x(t)`` for ``dmpc.simulate(leader=...)``
  (a leader whose input is known to the plant but not to the followers);
- :func:`rk4_step`: one classical Runge-Kutta step.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..errors import DimensionError, ParameterError
from ..validation import numbers, positive_float, positive_int

__all__ = ["SampledODE", "SubstepPlant", "rk4_step"]

#: ``step(t, h, X (N, n), U (N, m), D (N, m)) -> X (N, n)``: the team's states after ``h`` seconds.
StepFunction = Callable[[float, float, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
#: ``d(t, X (N, n)) -> (N, m)``: a matched disturbance of the whole team.
Disturbance = Callable[[float, np.ndarray], Any]


def rk4_step(f: Callable[[float, np.ndarray], np.ndarray], t: float, h: float, x: np.ndarray) -> np.ndarray:
    """One classical Runge-Kutta step of ``x' = f(t, x)`` from ``(t, x)`` over ``h`` seconds.

    Parameters
    ----------
    f : callable
        ``f(t, x) -> dx``, same shape as ``x``.
    t : float
        Start of the step, seconds.
    h : float
        Step, seconds.
    x : numpy.ndarray
        State at ``t`` (any shape).

    Returns
    -------
    numpy.ndarray
        State at ``t + h``.
    """
    k1 = f(t, x)
    k2 = f(t + h / 2, x + h / 2 * k1)
    k3 = f(t + h / 2, x + h / 2 * k2)
    k4 = f(t + h, x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


#: Most substeps of one step (a longer step is refused, not run for hours).
MAX_SUBSTEPS = 10**7


def substeps_of(period: float, dt: float) -> int:
    """Return the number of substeps of at most ``dt`` in a step of ``period`` seconds (at least 1)."""
    ratio = period / dt
    if not ratio <= MAX_SUBSTEPS:
        raise ParameterError(f"a step of {period:g} s in substeps of at most {dt:g} s would take {ratio:.3g} "
                             f"substeps (at most {MAX_SUBSTEPS:g})")  # fmt: skip
    return max(1, int(np.ceil(ratio - 1e-9)))


class SubstepPlant:
    """A team plant integrating every agent with substeps, inputs held, disturbance sampled per substep.

    Over a loop step ``[t, t + T)`` the plant makes ``n = ceil(T / dt)``
    substeps of ``h = T / n``: at ``t_j = t + j h`` it evaluates the disturbance
    ``D = d(t_j, X)`` on the current states of the whole team and advances
    ``X <- step(t_j, h, X, U, D)`` with the inputs ``U`` held.

    Parameters
    ----------
    step : callable
        ``step(t, h, X, U, D) -> X``: the agents' dynamics over ``h`` seconds,
        ``X`` (N, n), ``U`` and ``D`` (N, m).
    n, m : int
        State and input size of every agent.
    dt : float
        Largest substep, seconds.
    disturbance : callable, optional
        ``d(t, X) -> (N, m)`` (broadcastable); default zero.  The agents do not know it.
    name : str
        What ``step`` integrates, for :meth:`describe`.

    Raises
    ------
    ParameterError
        ``step`` or ``disturbance`` not callable, ``n``, ``m`` or ``dt`` not positive.
    """

    def __init__(
        self, step: StepFunction, n: int, m: int, dt: float, disturbance: Disturbance | None = None, name: str = ""
    ):
        if not callable(step):
            raise ParameterError(f"step must be a callable (t, h, X, U, D) -> X, got {step!r}")
        if disturbance is not None and not callable(disturbance):
            raise ParameterError(f"disturbance must be a callable (t, X) -> (N, m), got {disturbance!r}")
        self._step = step
        self.n = positive_int("n", n)
        self.m = positive_int("m", m)
        self.dt = positive_float("dt", dt)
        self.disturbance = disturbance
        self.name = str(name)

    def _disturbance(self, t: float, X: np.ndarray) -> np.ndarray:
        N = X.shape[0]
        if self.disturbance is None:
            return np.zeros((N, self.m))
        d = numbers(f"disturbance(t, x) at t = {t:g} s", self.disturbance(t, X.copy()), f"({N}, {self.m})")
        if d.shape != (N, self.m):
            try:
                d = np.broadcast_to(d, (N, self.m)).astype(float)
            except ValueError:
                raise DimensionError(
                    f"disturbance(t, x) must return an array of shape ({N}, {self.m}), got shape {d.shape}"
                ) from None
        return d

    def step(self, t: float, dt: float, x: Sequence[np.ndarray], u: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Return the states at ``t + dt`` (see the class docstring); ``x`` (n,) and ``u`` (m,) per agent."""
        X = np.array([np.asarray(xi, dtype=float) for xi in x]).reshape(len(x), self.n)
        U = np.array([np.asarray(ui, dtype=float) for ui in u]).reshape(len(u), self.m)
        n_sub = substeps_of(dt, self.dt)
        h = dt / n_sub
        with np.errstate(all="ignore"):
            for j in range(n_sub):
                tj = t + j * h
                X = np.asarray(self._step(tj, h, X, U, self._disturbance(tj, X)), dtype=float)
        return [row.copy() for row in X]

    def describe(self) -> dict[str, Any]:
        """JSON-able description (``result.meta["plant"]``)."""
        return {"type": "SubstepPlant", "dynamics": self.name, "substep": self.dt, "n": self.n, "m": self.m,
                "disturbance": None if self.disturbance is None else repr(self.disturbance)}  # fmt: skip


class SampledODE:
    """``x' = f(t, x)`` integrated with RK4 substeps, read at the samples ``t_k = k T``.

    The state at ``t_{k+1}`` is reached from ``t_k`` with ``n = ceil(T / dt)``
    RK4 steps of ``h = T / n`` at the times ``t_k + j h``; samples are cached, so
    reading ``x(t_k)`` for increasing ``k`` costs one sample's integration each.

    Parameters
    ----------
    f : callable
        ``f(t, x) -> dx``, ``x`` of shape (d,).
    x0 : array_like, shape (d,)
        ``x(0)``.
    period : float
        Sample period ``T``, seconds.
    dt : float
        Largest substep, seconds.

    Raises
    ------
    ParameterError
        Non-finite ``x0``, non-positive ``period`` or ``dt``; at call time, a time
        that is not a sample time ``k T`` with ``k >= 0``.
    """

    def __init__(self, f: Callable[[float, np.ndarray], np.ndarray], x0: object, period: float, dt: float):
        if not callable(f):
            raise ParameterError(f"f must be a callable (t, x) -> dx, got {f!r}")
        x = numbers("x0", x0, "(n,)").reshape(-1).copy()
        if not np.all(np.isfinite(x)):
            raise ParameterError(f"x0 must be finite, got {x.tolist()}")
        self.f = f
        self.period = positive_float("period", period)
        self.substeps = substeps_of(self.period, positive_float("dt", dt))
        self._samples = [x]

    def __call__(self, t: float) -> np.ndarray:
        """Return ``x(t)`` (d,) for a sample time ``t = k T``."""
        k = round(float(t) / self.period)
        if k < 0 or abs(float(t) - k * self.period) > 1e-9 * max(1.0, abs(float(t))):
            raise ParameterError(f"t must be a sample time k * {self.period:g} s with k >= 0, got t = {t!r}")
        h = self.period / self.substeps
        while len(self._samples) <= k:
            i = len(self._samples) - 1
            x = self._samples[-1]
            with np.errstate(all="ignore"):
                for j in range(self.substeps):
                    x = rk4_step(self.f, i * self.period + j * h, h, x)
            self._samples.append(x)
        return self._samples[k].copy()

    def __repr__(self) -> str:
        return f"SampledODE(period={self.period:g}, substeps={self.substeps})"
