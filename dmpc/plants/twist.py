"""Robots whose state is their pose and the speeds they were last commanded: ``(x, y, theta, v, omega)``.

The bounded fixed-time agents (:mod:`dmpc.fixedtime.bounded`) decide the command
``(v, omega)`` from the pose and keep the held speeds in their state (what a robot
reports as its twist).  :class:`TwistPlant` runs them on any team plant of poses
(the kinematic ``AgentPlants([UnicyclePlant()] * N)`` or a
:class:`~dmpc.plants.mujoco.MuJoCoPlant`): the command, clipped to the robot's
limits like any base driver clips ``cmd_vel``, is held over the sample.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..validation import positive_float

__all__ = ["TwistPlant"]


class TwistPlant:
    """Agents of state ``(x, y, theta, v, omega)`` and input ``(v, omega)`` on a team plant of poses.

    Parameters
    ----------
    pose_plant : Plant
        A team plant of unicycle poses: ``step(t, dt, x, u)`` with ``x`` (3,) and ``u``
        ``(v, omega)`` per robot.
    v_max, omega_max : float, optional
        The robot's limits: commands are clipped to ``|v| <= v_max``, ``|omega| <= omega_max``
        (default: not clipped).

    Raises
    ------
    ParameterError
        ``pose_plant`` without ``step``; a non-positive limit.
    """

    n = 5
    m = 2

    def __init__(self, pose_plant: Any, v_max: float | None = None, omega_max: float | None = None) -> None:
        if not callable(getattr(pose_plant, "step", None)):
            raise ParameterError(f"pose_plant must have a step(t, dt, x, u) method, got {type(pose_plant).__name__}")
        self.pose_plant = pose_plant
        self.v_max = None if v_max is None else positive_float("v_max", v_max)
        self.omega_max = None if omega_max is None else positive_float("omega_max", omega_max)
        #: Commands clipped so far (robot-samples): 0 when the controllers respect the limits.
        self.clipped = 0

    def step(self, t: float, dt: float, x: Sequence[np.ndarray], u: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Return the states at ``t + dt``: the new poses and the held (clipped) command; ``x`` (5,), ``u`` (2,)."""
        X = np.array([np.asarray(xi, dtype=float).reshape(5) for xi in x])
        U = np.array([np.asarray(ui, dtype=float).reshape(2) for ui in u])
        bad = ~(np.all(np.isfinite(X), axis=1) & np.all(np.isfinite(U), axis=1))
        cmd = np.where(bad[:, None], 0.0, U)
        lim = np.array([np.inf if self.v_max is None else self.v_max, np.inf if self.omega_max is None else
                        self.omega_max])  # fmt: skip
        clipped = np.clip(cmd, -lim, lim)
        self.clipped += int(np.sum(np.any(clipped != cmd, axis=1)))
        poses = np.where(bad[:, None], 0.0, X[:, :3])
        moved = np.array(self.pose_plant.step(t, dt, list(poses), list(clipped)), dtype=float).reshape(-1, 3)
        out = np.column_stack([moved, clipped])
        out[bad] = np.nan
        return [row.copy() for row in out]

    def describe(self) -> dict[str, Any]:
        """JSON-able description, with the pose plant's."""
        inner = self.pose_plant.describe() if callable(getattr(self.pose_plant, "describe", None)) else None
        return {"type": "TwistPlant", "plant": (inner or {}).get("plant", "kinematic"), "v_max": self.v_max,
                "omega_max": self.omega_max, "clipped": self.clipped,
                "command": "(v, omega) clipped to the limits and held over the sample",
                "pose_plant": inner}  # fmt: skip
