r"""The bounded unicycle as the fixed-time engine sees it: pose-and-speed state, dynamics, checks, views.

Shared by :class:`~dmpc.fixedtime.bounded_tracking.BoundedUnicycleTracking` and
:class:`~dmpc.fixedtime.bounded_consensus.BoundedUnicycleProtocol`.  The state of a robot (and of the
leader) is ``(x, y, theta, v, omega)``: its pose and the speeds it was last commanded (held over the
sample); the input is the command ``(v, omega)``.

* :func:`twist_leader_rhs`, :func:`twist_plant_step` -- the leader/reference dynamics and the robots'
  exact step on arcs with the command held and clipped to the robot's limits;
* the input checks of the initial states;
* :func:`as_chained`, :func:`path_errors` -- a run in the thesis's chained coordinates and its
  path-frame errors.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import DimensionError, ParameterError
from ..plants.kinematics import exact_step
from .chained import pose_to_chained
from .pathframe import frenet_coordinates
from .result import FixedTimeResult

__all__ = ["STATE_NAMES", "UNITS", "as_chained", "path_errors", "twist_leader_rhs", "twist_plant_step"]

#: State of a robot (and of the leader): pose and the held speeds.
STATE_NAMES = ["x", "y", "theta", "v", "omega"]
#: Units of the state and of the input (the command ``(v, omega)``).
UNITS = {"x": ["m", "m", "rad", "m/s", "rad/s"], "y": ["m", "m", "rad", "m/s", "rad/s"], "u": ["m/s", "rad/s"]}
#: Mode code of a robot that has not decided yet (before ``T_o``).
NOT_STARTED = -1


def twist_leader_rhs(x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
    """Leader (reference) dynamics: ``(v cos theta, v sin theta, omega, a, alpha)``, ``u0 = (a, alpha)`` (2,)."""
    return np.array([x0[3] * math.cos(x0[2]), x0[3] * math.sin(x0[2]), x0[4], u0[0], u0[1]])


def twist_plant_step(h: float, x: np.ndarray, u: np.ndarray, d: np.ndarray, limits: tuple[float, float] | None
                     ) -> np.ndarray:  # fmt: skip
    """Robots over ``h`` seconds: the command ``u`` (rows, 2) clipped to ``limits``, plus ``d``, on exact arcs.

    Parameters
    ----------
    h : float
        Step, seconds.
    x : numpy.ndarray, shape (rows, 5)
        States ``(x, y, theta, v, omega)``.
    u, d : numpy.ndarray, shape (rows, 2)
        Commanded speeds and a disturbance added to the applied speeds (slip).
    limits : (float, float) or None
        The robot's own saturation ``(v_max, omega_max)`` (none: unsaturated).

    Returns
    -------
    numpy.ndarray, shape (rows, 5)
        New states; their speeds are the commands after the saturation (what the robot was told).
    """
    cmd = np.asarray(u, dtype=float)
    if limits is not None:
        cmd = np.column_stack([np.clip(cmd[:, 0], -limits[0], limits[0]), np.clip(cmd[:, 1], -limits[1], limits[1])])
    pose = exact_step(x[:, :3], cmd + d, h)
    return np.column_stack([pose, cmd])


def _validate_states(name: str, value: object, rows: int | None = None) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] not in (3, 5) or (rows is not None and arr.shape[0] != rows):
        want = f"({rows}, 3) or ({rows}, 5)" if rows is not None else "(3,), (5,), (N, 3) or (N, 5)"
        raise DimensionError(f"{name} must have shape {want} (poses, or poses and speeds), got {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite")
    if arr.shape[1] == 3:
        arr = np.column_stack([arr, np.zeros((arr.shape[0], 2))])
    return arr


def _leader_state(value: object) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (5,):
        raise DimensionError(f"leader_x0 must have shape (5,): (x, y, theta, v, omega), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError("leader_x0 must be finite")
    if not arr[3] > 0:
        raise ParameterError(f"the reference speed leader_x0[3] must be > 0 (the path frame needs a moving "
                             f"reference), got {arr[3]!r}")  # fmt: skip
    return arr


def as_chained(res: FixedTimeResult) -> FixedTimeResult:
    """Return the same run in the thesis's chained coordinates ``(theta, omega, q2, q3)`` (chapter 5 figures).

    ``x``, ``x_leader``, ``x_hat`` become chained states of the poses and turn rates;
    ``u`` the chained inputs the commands correspond to, ``u1 = (omega_{k+1} - omega_k) / T``
    and ``u2 = v - q2 omega``.  The pose-and-speed record stays in ``extras["state"]``,
    ``extras["leader_state"]``.

    Parameters
    ----------
    res : FixedTimeResult
        A result of :class:`~dmpc.fixedtime.bounded_tracking.BoundedUnicycleTracking` or
        :class:`~dmpc.fixedtime.bounded_consensus.BoundedUnicycleProtocol`.

    Returns
    -------
    FixedTimeResult
    """
    x, lead = res.x, res.x_leader
    z = pose_to_chained(x[..., :3], x[..., 4])
    zl = pose_to_chained(lead[:, :3], lead[:, 4])
    zh = pose_to_chained(res.x_hat[..., :3], res.x_hat[..., 4]) if "estimate" in res.extras else z
    T = float(res.T) if res.T else 1.0
    u1 = (res.u[..., 1] - x[:-1, :, 4]) / T
    u2 = res.u[..., 0] - z[:-1, :, 2] * res.u[..., 1]
    extras = {k: v for k, v in res.extras.items() if k not in ("estimate", "reference_offset")}
    extras.update(state=x.copy(), leader_state=lead.copy(), estimate=zh)
    out = FixedTimeResult(
        t=res.t, y=z, u=np.stack([u1, u2], axis=-1), du=res.du, status=res.status, solve_time=res.solve_time,
        iterations=res.iterations, fallback=res.fallback, graph_index=res.graph_index, T=res.T, x=z, leader=zl,
        meta={**res.meta, "state_names": ["theta", "omega", "q2", "q3"],
              "x_coordinates": "chained (theta, omega, q2, q3) of the poses; pose and speeds in extras['state']"},
        extras=extras, kind="fixed-time",
    )  # fmt: skip
    return out


def _fixed_steps(kwargs: dict[str, Any], sample_period: float | None) -> None:
    """Continuous mode: steps of ``dt`` throughout (the laws are bounded, nothing is stiff).

    The engine's magnitude-aware step control would halve the step at every jump of the
    commands (a mode switch), which the held speeds in the state show as an ``O(1)`` change.
    """
    if sample_period is None:
        kwargs.setdefault("max_rel_change", 1e12)


def path_errors(res: FixedTimeResult, offsets: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Path-frame errors ``z1, d, psi`` (K, N) of a bounded run (references: the leader plus ``offsets``)."""
    K, N = res.x.shape[:2]
    off = np.zeros((N, 2)) if offsets is None else np.asarray(offsets, dtype=float)
    out = {key: np.empty((K, N)) for key in ("z1", "d", "psi")}
    for k in range(K):
        ref = np.broadcast_to(res.x_leader[k], (N, 5)).copy()
        ref[:, :2] += off
        fc = frenet_coordinates(res.x[k, :, :3], ref)
        for key in out:
            out[key][k] = fc[key]
    return out
