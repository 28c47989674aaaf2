"""The exact unicycle plant: poses advance on arcs with ``(v, omega)`` held over the step."""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import agent_step_arrays, step_length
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

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"type": "UnicyclePlant", "integration": "exact arc, inputs held over the step"}
