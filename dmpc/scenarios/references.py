"""Reference trajectories shared by the unicycle scenarios: the line-plus-circle path of thesis 5.4.1.

The path itself (speed, radius, line length) is not in the thesis text: ``v = 0.3
m/s``, radius 1 m, 6 s of line from the origin, a 1 s cosine ramp of the turn rate
into the circle.  The NMPC scenarios read it as poses (:func:`line_circle_pose`),
the thesis's chained-form tracker as a chained state and input
(``dmpc.scenarios.fixedtime_unicycle.reference_line_circle``), the bounded
fixed-time laws as poses with speeds (:func:`line_circle_state`) or as the
reference's initial state and accelerations (:func:`line_circle_accelerations`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .registry import Param

__all__ = ["LINE_CIRCLE_PARAMS", "line_circle_accelerations", "line_circle_omega", "line_circle_pose",
           "line_circle_state"]  # fmt: skip

#: The line-plus-circle path of thesis 5.4.1 and the robot's start: the parameters of every tracking scenario.
LINE_CIRCLE_PARAMS = (
    Param("pose0", "array", (-2.0, -2.0, 0.0), "initial pose (x, y in m, theta in rad)"),
    Param("v_ref", "float", 0.3, "reference speed, m/s"),
    Param("radius", "float", 1.0, "radius of the reference circle, m"),
    Param("t_line", "float", 6.0, "duration of the straight segment, s"),
)


def line_circle_omega(v: float = 0.3, radius: float = 1.0, t_line: float = 6.0, t_ramp: float = 1.0
                      ) -> tuple[Callable[[float], float], Callable[[float], float]]:  # fmt: skip
    """Return the reference's turn rate ``omega(t)`` and its derivative: 0 on the line, a cosine ramp to ``v / radius``.

    Returns
    -------
    omega, omega_dot : callable
        ``t -> rad/s`` and ``t -> rad/s^2``.
    """
    w_c = v / radius

    def omega(t: float) -> float:
        s = min(max((t - t_line) / t_ramp, 0.0), 1.0)
        return float(w_c * 0.5 * (1 - np.cos(np.pi * s)))

    def omega_dot(t: float) -> float:
        s = (t - t_line) / t_ramp
        return float(w_c * 0.5 * np.pi / t_ramp * np.sin(np.pi * s)) if 0.0 < s < 1.0 else 0.0

    return omega, omega_dot


def line_circle_pose(
    t_final: float,
    v: float = 0.3,
    radius: float = 1.0,
    t_line: float = 6.0,
    t_ramp: float = 1.0,
    dt: float = 1e-3,
) -> Any:
    """Return the pose ``t -> (x, y, theta)`` of the line-plus-circle reference (thesis Fig. 5.13).

    From the origin with heading 0: straight at ``v`` for ``t_line`` seconds,
    then ``omega`` rises along a cosine ramp over ``t_ramp`` to ``v / radius``
    and the reference circles.  Integrated with RK4 on a ``dt`` grid and
    interpolated linearly (headings are not wrapped).

    Returns
    -------
    callable
        ``pose(t) -> numpy.ndarray (3,)``; ``t`` is clipped to ``[0, t_final + 5]``.
    """
    from ..plants.kinematics import rk4_step

    omega, _ = line_circle_omega(v, radius, t_line, t_ramp)
    n = int(np.ceil((t_final + 5.0) / dt)) + 1
    grid = np.arange(n) * dt
    poses = np.zeros((n, 3))
    for k in range(n - 1):
        # Midpoint value of the (smooth) omega over the small step.
        poses[k + 1] = rk4_step(poses[k], np.array([v, omega(grid[k] + dt / 2)]), dt)

    columns = [np.ascontiguousarray(poses[:, c]) for c in range(3)]  # np.interp copies a strided column per call
    end = float(grid[-1])

    def pose(t: float) -> np.ndarray:
        tt = min(max(float(t), 0.0), end)
        return np.array([np.interp(tt, grid, col) for col in columns])

    return pose


def line_circle_state(t_final: float, v: float = 0.3, radius: float = 1.0, t_line: float = 6.0, t_ramp: float = 1.0,
                      dt: float = 1e-3) -> Callable[[float], np.ndarray]:  # fmt: skip
    """Return ``t -> (x, y, theta, v, omega)``: :func:`line_circle_pose` with the reference's speeds.

    This is the leader of the bounded fixed-time tracker (:mod:`dmpc.fixedtime.bounded`),
    which needs the reference's speeds with its pose.
    """
    pose = line_circle_pose(t_final, v, radius, t_line, t_ramp, dt)
    omega, _ = line_circle_omega(v, radius, t_line, t_ramp)

    def state(t: float) -> np.ndarray:
        return np.concatenate([pose(t), [v, omega(t)]])

    return state


def line_circle_accelerations(v: float = 0.3, radius: float = 1.0, t_line: float = 6.0, t_ramp: float = 1.0
                              ) -> tuple[np.ndarray, Callable[[float], np.ndarray]]:  # fmt: skip
    """Return the reference's state at ``t = 0`` and its accelerations ``t -> (dv/dt, domega/dt)``.

    The form :meth:`dmpc.fixedtime.BoundedUnicycleTracking.simulate` takes (``leader_x0``,
    ``leader_input``): the fixed-time engine integrates the reference from them.
    """
    _, omega_dot = line_circle_omega(v, radius, t_line, t_ramp)

    def acc(t: float) -> np.ndarray:
        return np.array([0.0, omega_dot(t)])

    return np.array([0.0, 0.0, 0.0, float(v), 0.0]), acc
