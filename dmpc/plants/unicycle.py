"""The exact unicycle plant: poses advance on arcs with ``(v, omega)`` held over the step."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import DimensionError
from ..validation import FLOAT64
from .base import agent_step_arrays, stack_vectors, step_length
from .kinematics import exact_pose, exact_step

__all__ = ["UnicyclePlant"]


class UnicyclePlant:
    """Kinematic unicycle ``(x' = v cos th, y' = v sin th, th' = omega)``, integrated exactly.

    The NMPC predicts with RK4, so prediction and plant differ by the RK4
    truncation error only (SPEC section 7).
    """

    n = 3
    m = 2

    def step(self, t: float, dt: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Return the poses after ``dt`` seconds; ``x`` (3,) or (K, 3), ``u`` (2,) or (K, 2)."""
        x, u = agent_step_arrays(x, u, 3, 2)
        if x.ndim == 1:  # one agent (what the loop and each runtime process pass): scalar math, same arithmetic
            return exact_pose(x, u, step_length(dt))
        return exact_step(x, u, step_length(dt))

    def step_rows(self, t: float, dt: float, xs: Sequence[np.ndarray], us: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Return :meth:`step` of each pose ``xs[i]`` (3,) under ``us[i]`` (2,), its numbers, in one call.

        The arithmetic of the one-agent step (:func:`~dmpc.plants.kinematics.exact_pose`) in the same order,
        on arrays of the team, with the trigonometric functions of Python's ``math`` (the ones it calls; numpy's
        may differ in the last bit).  Vectors that are not float arrays of their sizes, and teams with a value
        that is not finite (``math.sin`` refuses infinities), go through :meth:`step` one by one, which converts
        them, words what is wrong or raises what it raises.

        Returns
        -------
        list of numpy.ndarray, shapes (3,)
            The poses after ``dt`` seconds (rows of one array).

        Raises
        ------
        DimensionError
            If the lists differ in length (and what :meth:`step` raises for a vector of the wrong size).
        """
        if len(xs) != len(us):
            raise DimensionError(f"xs and us must hold one vector per agent, got {len(xs)} and {len(us)}")
        if not xs:
            return []
        X, U = stack_vectors(xs, 3), stack_vectors(us, 2)  # (K, 3), (K, 2)
        if X is None or U is None:
            return [self.step(t, dt, x, u) for x, u in zip(xs, us)]
        T = step_length(dt)
        if not (np.isfinite(X).all() and np.isfinite(U).all()):
            return [self.step(t, dt, x, u) for x, u in zip(xs, us)]
        th, v, w = X[:, 2], U[:, 0], U[:, 1]
        dth = w * T
        half = dth / 2
        small = np.abs(dth) < 1e-9  # the straight-line limit, as exact_pose
        K = len(xs)
        factor = np.fromiter(map(math.sin, half.tolist()), FLOAT64, K) / np.where(small, 1.0, half)
        if small.any():
            idx = np.flatnonzero(small)
            factor[idx] = [1.0 - d**2 / 24.0 for d in dth[idx].tolist()]
        mid = (th + half).tolist()
        vTf = v * T * factor
        out = np.empty((len(xs), 3))
        out[:, 0] = X[:, 0] + vTf * np.fromiter(map(math.cos, mid), FLOAT64, K)
        out[:, 1] = X[:, 1] + vTf * np.fromiter(map(math.sin, mid), FLOAT64, K)
        out[:, 2] = th + dth
        return list(out)

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"type": "UnicyclePlant", "integration": "exact arc, inputs held over the step"}
