"""How an agent's state and input sit on a planar mobile base: the robot kinds the ROS 2 plant drives.

A base reports its pose ``(x, y, theta)`` and velocity (``nav_msgs/Odometry``)
and takes a velocity command (``geometry_msgs/Twist``: ``linear.x``,
``linear.y`` in its own frame, ``angular.z``).  :func:`body_for` picks, from a
controller's state and input units, what the agent's state is and what its
input means:

=====================  ==================  ===========================  =======================================
body                   controller          state from odometry          command from the input ``u``
=====================  ==================  ===========================  =======================================
``unicycle``           (m, m, rad) /       the pose ``(x, y, theta)``   ``u = (v, omega)``: ``linear.x = v``,
                       (m/s, rad/s)                                     ``angular.z = omega``
``holonomic``          (m, m) / (m/s, m/s) the position ``(x, y)``      ``u`` = world velocity, turned into the
                       (or 1-D)                                         base frame (``linear.x``, ``linear.y``)
``double-integrator``  (m, m, m/s, m/s) /  position and world velocity  velocity set-point ``v + T u`` (world),
                       (m/s^2, m/s^2)                                   turned into the base frame
=====================  ==================  ===========================  =======================================

Any other controller is refused before the run starts (:class:`~dmpc.errors.ParameterError`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ParameterError

__all__ = ["BODIES", "Body", "body_for", "clamp_command"]

#: The robot kinds :func:`body_for` knows.
BODIES = ("unicycle", "holonomic", "double-integrator")


@dataclass(frozen=True)
class Body:
    """The map between a controller's vectors and a planar base.

    Attributes
    ----------
    kind : str
        One of :data:`BODIES`.
    dim : int
        Position components in the state (1 or 2; 2 for the unicycle).
    """

    kind: str
    dim: int = 2

    def state(self, pose: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Return the agent's state from the world pose (3,) and world velocity (2,) of its base."""
        if self.kind == "unicycle":
            return np.array(pose, dtype=float)
        if self.kind == "holonomic":
            return np.array(pose[: self.dim], dtype=float)
        return np.concatenate([pose[: self.dim], velocity[: self.dim]]).astype(float)

    def pose(self, state: np.ndarray, heading: float = 0.0) -> np.ndarray:
        """Return a world pose (3,) of a state (where a simulated robot starts)."""
        s = np.asarray(state, dtype=float)
        if self.kind == "unicycle":
            return s[:3].copy()
        p = np.zeros(3)
        p[: self.dim] = s[: self.dim]
        p[2] = heading
        return p

    def command(self, u: np.ndarray, pose: np.ndarray, velocity: np.ndarray, T: float) -> np.ndarray:
        """Return the base-frame command ``(linear.x, linear.y, angular.z)`` (3,) for input ``u``.

        Parameters
        ----------
        u : numpy.ndarray, shape (m,)
            The controller's input.
        pose : numpy.ndarray, shape (3,)
            The base's world pose.
        velocity : numpy.ndarray, shape (2,)
            The base's world velocity (double integrator).
        T : float
            Sampling period (s).
        """
        u = np.asarray(u, dtype=float).reshape(-1)
        if self.kind == "unicycle":
            return np.array([u[0], 0.0, u[1]])
        world = np.zeros(2)
        if self.kind == "holonomic":
            world[: self.dim] = u[: self.dim]
        else:
            world[: self.dim] = velocity[: self.dim] + T * u[: self.dim]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        return np.array([c * world[0] + s * world[1], -s * world[0] + c * world[1], 0.0])

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"kind": self.kind, "dim": self.dim}


def body_for(controller: Any) -> Body:
    """Return the :class:`Body` of an agent's controller, from its state and input units.

    Raises
    ------
    ParameterError
        The controller is none of the kinds a planar base can carry (see the module docstring).
    """
    xs = tuple(getattr(controller, "state_units", ()) or ())
    us = tuple(getattr(controller, "input_units", ()) or ())
    if xs == ("m", "m", "rad") and us == ("m/s", "rad/s"):
        return Body("unicycle", 2)
    if len(xs) in (1, 2) and xs == ("m",) * len(xs) and us == ("m/s",) * len(xs):
        return Body("holonomic", len(xs))
    d = len(xs) // 2
    if d in (1, 2) and xs == ("m",) * d + ("m/s",) * d and us == ("m/s^2",) * d:
        return Body("double-integrator", d)
    raise ParameterError(
        f"a ROS 2 robot carries unicycle agents (state m, m, rad; input m/s, rad/s), single integrators (positions, "
        f"velocity inputs) or double integrators (positions and velocities, accelerations); got a "
        f"{getattr(controller, 'kind', type(controller).__name__)} with state units {xs} and input units {us}"
    )


def clamp_command(cmd: np.ndarray, v_max: float, omega_max: float, body: Body) -> tuple[np.ndarray, bool]:
    """Return ``cmd`` (3,) within the limits, and whether it was changed; a non-finite command becomes zero.

    A unicycle's forward speed and turn rate are clipped separately (what a base's limiter does);
    a holonomic base's planar velocity is scaled to norm ``v_max`` (its direction kept).
    """
    cmd = np.asarray(cmd, dtype=float).reshape(3)
    if not np.all(np.isfinite(cmd)):
        return np.zeros(3), True
    out = cmd.copy()
    if body.kind == "unicycle":
        out[0] = min(max(out[0], -v_max), v_max)
        out[1] = 0.0
    else:
        speed = math.hypot(out[0], out[1])
        if speed > v_max:
            out[:2] *= v_max / speed
    out[2] = min(max(out[2], -omega_max), omega_max)
    return out, bool(np.any(out != cmd))
