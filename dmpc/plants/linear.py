"""Linear plants ``x(k+1) = A x(k) + B u(k)`` (the prediction model by default).

Every entry of the next state is a sum taken left to right, ``A_i1 x_1 + ... + A_in x_n + B_i1 u_1 + ... +
B_im u_m``, each product rounded (:func:`affine_rows`, elementwise operations).  No BLAS product is
involved: a BLAS sums in blocks whose order depends on the processor and on how many agents are stacked,
while these numbers are the same for one agent (the runtime's process), for a team's agents stepped
together (the per-agent loop) and for a stack of runs (the array engine).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import DimensionError, ParameterError
from ..models import LinearModel, discretize
from .base import agent_step_arrays, stack_vectors, step_length

__all__ = ["LinearPlant", "affine_rows"]


def affine_rows(A: np.ndarray, B: np.ndarray, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Return ``X A' + U B'`` (K, r), each entry summed left to right over the columns of ``[A, B]``.

    Parameters
    ----------
    A : numpy.ndarray, shape (r, n)
    B : numpy.ndarray, shape (r, m)
    X : numpy.ndarray, shape (K, n)
        One state per row.
    U : numpy.ndarray, shape (K, m)
        One input per row.

    Returns
    -------
    numpy.ndarray, shape (K, r)
        Row ``k`` is ``A X[k] + B U[k]``: every product rounded, then the running sum
        ``A_i1 x_1 + A_i2 x_2 + ... + B_im u_m`` (:func:`numpy.cumsum`, a sequential sum).  Elementwise
        operations only, so the numbers (NaN included) do not depend on ``K`` or on the processor.
    """
    XU = np.concatenate([X, U], axis=1)
    return (XU[:, None, :] * np.concatenate([A, B], axis=1)).cumsum(axis=2)[:, :, -1].copy()


class LinearPlant:
    """An agent plant from a :class:`~dmpc.models.LinearModel`.

    Over a step of the model's own period ``T`` it is exactly ``A x + B u``.
    A loop that ticks faster (a team with several sampling periods) asks for
    other step lengths; they are discretised exactly from the continuous-time
    model the :class:`~dmpc.models.LinearModel` came from (``discretize``), so
    a model given only by ``(A, B)`` refuses them.

    Parameters
    ----------
    model : LinearModel
        The agent's dynamics.
    """

    def __init__(self, model: LinearModel):
        if not isinstance(model, LinearModel):
            raise ParameterError(f"model must be a LinearModel, got {type(model).__name__}")
        self.model = model
        self.n, self.m = model.n, model.m
        self._own = (model.A, model.B)
        self._other: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._last: tuple[float, tuple[np.ndarray, np.ndarray]] = (float("nan"), self._own)  # NaN: no call yet

    def _matrices(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        if abs(dt - self.model.T) <= 1e-12 * self.model.T:
            return self._own
        key = round(dt, 15)
        if key not in self._other:
            if self.model.Ac is None:
                raise ParameterError(
                    f"a step of {dt:g} s was asked of a model discretised at T = {self.model.T:g} s without its "
                    "continuous-time matrices; build it with dmpc.models.discretize (or the integrator factories)"
                )
            d = discretize(self.model.Ac, self.model.Bc, dt, self.model.method)
            self._other[key] = (d.A, d.B)
        return self._other[key]

    def _step_matrices(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(A, B)`` of a step of ``dt`` seconds (checked once: a repeated ``dt`` reuses them)."""
        last = self._last
        if dt == last[0]:  # the step of the previous call (already checked): its matrices
            return last[1]
        matrices = self._matrices(step_length(dt))
        self._last = (dt, matrices)
        return matrices

    def step(self, t: float, dt: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Return ``A x + B u`` for ``x`` (n,) or (K, n) and ``u`` (m,) or (K, m)."""
        x, u = agent_step_arrays(x, u, self.n, self.m)
        A, B = self._step_matrices(dt)
        if x.ndim == 1:
            return affine_rows(A, B, x[None], u[None])[0]
        return affine_rows(A, B, x, u)

    def step_rows(self, t: float, dt: float, xs: Sequence[np.ndarray], us: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Return ``A x_i + B u_i`` for each pair of float vectors ``xs[i]`` (n,), ``us[i]`` (m,): :meth:`step` on each.

        Vectors that are not float arrays of their sizes go through :meth:`step` one by one, which converts
        them or words what is wrong.

        Raises
        ------
        DimensionError
            If the lists differ in length, or a vector has the wrong size.
        """
        if len(xs) != len(us):
            raise DimensionError(f"xs and us must hold one vector per agent, got {len(xs)} and {len(us)}")
        X, U = stack_vectors(xs, self.n), stack_vectors(us, self.m)  # (K, n), (K, m)
        if xs and (X is None or U is None):
            return [self.step(t, dt, x, u) for x, u in zip(xs, us)]  # the one-agent call words what is wrong
        A, B = self._step_matrices(dt)
        if not xs:
            return []
        return list(affine_rows(A, B, X, U))

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"type": "LinearPlant", "model": self.model.describe()}
