"""Unicycle kinematics, its RK4 and exact discretisations and the Minilab limits (SPEC section 7).

The one home of the model: the NMPC (its RK4 prediction, numeric and CasADi), the RTI shift, the
simulated plants and robots, the leaders and the fixed-time laws all take it from here.

State ``x = (x, y, theta)`` (m, m, rad), input ``u = (v, omega)`` (m/s, rad/s)::

    x' = v cos(theta),   y' = v sin(theta),   theta' = omega.

The controllers predict with one (or a few) classical Runge-Kutta 4 steps per
sampling period ``T`` (Minilab: 10 Hz, ``T = 0.1 s``); the simulated plant uses
the exact solution for inputs held over the period (:func:`exact_step`), so the
prediction model and the plant differ by the RK4 truncation error only.

Only numpy is needed here; :func:`casadi_rk4` imports CasADi when called.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import DimensionError
from ..validation import as_array, positive_float, positive_int

__all__ = [
    "OMEGA_MAX",
    "T_MINILAB",
    "V_HARDWARE_MAX",
    "V_SAFE",
    "casadi_rk4",
    "exact_pose",
    "exact_step",
    "rk4_pose",
    "rk4_step",
    "rollout",
    "rollouts",
    "unicycle_rhs",
    "wrap_angle",
]

#: Sampling period of the Minilab robots, seconds (10 Hz).
T_MINILAB = 0.1
#: Linear-speed safety cap used by default, m/s.
V_SAFE = 0.8
#: Largest linear speed of the Minilab, m/s (bounds beyond it are rejected).
V_HARDWARE_MAX = 1.5
#: Default angular-rate bound, rad/s.  This is the bound the controllers assume
#: (about 115 deg/s), not a manufacturer figure.
OMEGA_MAX = 2.0


def unicycle_rhs(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Return ``x'`` of the unicycle.

    Parameters
    ----------
    x : numpy.ndarray, shape (..., 3)
        Poses ``(x, y, theta)``, m and rad.
    u : numpy.ndarray, shape (..., 2)
        Inputs ``(v, omega)``, m/s and rad/s.

    Returns
    -------
    numpy.ndarray, shape (..., 3)
        ``(v cos theta, v sin theta, omega)``.
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    th = x[..., 2]
    return np.stack([u[..., 0] * np.cos(th), u[..., 0] * np.sin(th), u[..., 1] + 0.0 * th], axis=-1)


def rk4_step(x: np.ndarray, u: np.ndarray, T: float, substeps: int = 1) -> np.ndarray:
    """Advance the pose by ``T`` seconds with ``substeps`` RK4 steps, input held.

    Parameters
    ----------
    x : numpy.ndarray, shape (..., 3)
        Poses at ``t``.
    u : numpy.ndarray, shape (..., 2)
        Inputs held over ``[t, t + T]``.
    T : float
        Step length, seconds.
    substeps : int
        Number of RK4 steps of length ``T / substeps``.

    Returns
    -------
    numpy.ndarray, shape (..., 3)
        Poses at ``t + T``.
    """
    h = float(T) / int(substeps)
    x = np.asarray(x, dtype=float)
    for _ in range(int(substeps)):
        k1 = unicycle_rhs(x, u)
        k2 = unicycle_rhs(x + h / 2 * k1, u)
        k3 = unicycle_rhs(x + h / 2 * k2, u)
        k4 = unicycle_rhs(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def exact_step(x: np.ndarray, u: np.ndarray, T: float) -> np.ndarray:
    """Advance the pose by ``T`` seconds exactly, input held (the simulated plant).

    For ``omega != 0`` the robot moves on an arc of radius ``v / omega``;
    for ``|omega T| < 1e-9`` the straight-line limit is used.

    Parameters
    ----------
    x : numpy.ndarray, shape (..., 3)
        Poses at ``t``.
    u : numpy.ndarray, shape (..., 2)
        Inputs ``(v, omega)`` held over the step.
    T : float
        Step length, seconds.

    Returns
    -------
    numpy.ndarray, shape (..., 3)
        Poses at ``t + T`` (heading not wrapped).
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    th, v, w = x[..., 2], u[..., 0], u[..., 1]
    dth = w * T
    small = np.abs(dth) < 1e-9
    safe = np.where(small, 1.0, dth)
    # sin(th + dth) - sin(th) = 2 cos(th + dth/2) sin(dth/2); divided by dth -> sinc form.
    factor = np.where(small, 1.0 - dth**2 / 24.0, np.sin(safe / 2) / (safe / 2))
    mid = th + dth / 2
    dx = v * T * factor * np.cos(mid)
    dy = v * T * factor * np.sin(mid)
    return np.stack([x[..., 0] + dx, x[..., 1] + dy, th + dth], axis=-1)


def exact_pose(x: np.ndarray, u: np.ndarray, T: float) -> np.ndarray:
    """Return :func:`exact_step` of one pose (3,) under one input (2,), in scalar math.

    The same arithmetic as the array version, in the same order, without its per-call array overhead
    (the plant of every agent, every step).
    """
    px, py, th = x.tolist() if isinstance(x, np.ndarray) else (float(v) for v in x)
    v, w = u.tolist() if isinstance(u, np.ndarray) else (float(c) for c in u)
    dth = w * T
    if abs(dth) < 1e-9:  # the straight-line limit
        factor = 1.0 - dth**2 / 24.0
    else:
        factor = math.sin(dth / 2) / (dth / 2)
    mid = th + dth / 2
    return np.array((px + v * T * factor * math.cos(mid), py + v * T * factor * math.sin(mid), th + dth))


def rk4_pose(x: np.ndarray, u: np.ndarray, T: float, substeps: int = 1) -> np.ndarray:
    """Return :func:`rk4_step` of one pose (3,) under one input (2,), in scalar math.

    The same arithmetic as the array version, without its per-call array overhead (used by the shift of
    the RTI mode, on the critical path of every sample); one step of :func:`rollout`'s loop.
    """
    return _rk4_rollout(x, np.asarray(u, dtype=float).reshape(1, 2), float(T) / int(substeps), int(substeps))[0]


def _rk4_rollout(x0: np.ndarray, u: np.ndarray, h: float, substeps: int) -> np.ndarray:
    """Return the RK4 poses (K, 3) of the inputs ``u`` (K, 2) from ``x0`` (3,).

    :func:`rk4_step` in scalar form on Python floats (no array per step; ``k3`` has the heading of ``k2``,
    since ``theta' = omega`` does not depend on the state).
    """
    px, py, th = (float(v) for v in x0)
    rows = []
    for v, w in u.tolist():
        for _ in range(substeps):
            c1, s1 = v * math.cos(th), v * math.sin(th)
            t2 = th + h / 2 * w
            c2, s2 = v * math.cos(t2), v * math.sin(t2)
            c4, s4 = v * math.cos(th + h * w), v * math.sin(th + h * w)
            px = px + h / 6 * (c1 + 4 * c2 + c4)
            py = py + h / 6 * (s1 + 4 * s2 + s4)
            th = th + h * w
        rows.append((px, py, th))
    return np.array(rows, dtype=float).reshape(len(rows), 3)


def rollouts(x0: np.ndarray, u: np.ndarray, T: float, substeps: int = 1) -> np.ndarray:
    """Return the RK4 rollouts of many poses at once: :func:`rollout` of every row, as array operations.

    The arithmetic of :func:`rollout` (the scalar RK4 of one pose) on arrays over the poses and the horizon
    (a few numpy passes instead of a Python loop per pose, or per stage), so the rows agree with it to rounding.

    Parameters
    ----------
    x0 : numpy.ndarray, shape (N, 3)
        Initial poses.
    u : numpy.ndarray, shape (N, K, 2)
        Inputs of each pose, held over ``T`` each.
    T : float
        Sampling period, seconds.
    substeps : int
        RK4 steps per period.

    Returns
    -------
    numpy.ndarray, shape (N, K, 3)
        Poses ``x(1..K)`` of every row.
    """
    x0 = np.asarray(x0, dtype=float)
    u = np.asarray(u, dtype=float)
    if x0.ndim != 2 or x0.shape[1] != 3 or u.ndim != 3 or u.shape[2] != 2 or u.shape[0] != x0.shape[0]:
        raise DimensionError(f"rollouts needs x0 (N, 3) and u (N, K, 2), got shapes {x0.shape} and {u.shape}")
    substeps = int(substeps)
    h = float(T) / substeps
    N, K = u.shape[:2]
    S = K * substeps  # RK4 steps of every row
    v, w = u[:, :, 0], u[:, :, 1]
    if substeps > 1:
        v, w = np.repeat(v, substeps, axis=1), np.repeat(w, substeps, axis=1)
    # The loop of the per-pose RK4 as passes over the whole horizon (the same operations on the same operands:
    # the same bits where numpy's sin and cos are the C library's; numpy's AVX-512 routines (SVML) can differ
    # from them in the last bit, numpy issue 23523): the headings th_0..th_S, th_{j+1} = th_j + h w_j, summed
    # left to right (a cumulative sum adds in the loop's order); the last stage's heading th_j + h w_j is
    # th_{j+1}; then the position increments of every step, summed left to right.
    th = np.empty((N, S + 1))
    th[:, 0] = x0[:, 2]
    np.multiply(h, w, out=th[:, 1:])
    np.add.accumulate(th, axis=1, out=th)
    t2 = th[:, :-1] + h / 2 * w
    c, s = np.cos(th), np.sin(th)
    c2, s2 = np.cos(t2), np.sin(t2)
    px, py = np.empty((N, S + 1)), np.empty((N, S + 1))
    px[:, 0], py[:, 0] = x0[:, 0], x0[:, 1]
    px[:, 1:] = h / 6 * (v * c[:, :-1] + 4 * (v * c2) + v * c[:, 1:])
    py[:, 1:] = h / 6 * (v * s[:, :-1] + 4 * (v * s2) + v * s[:, 1:])
    np.add.accumulate(px, axis=1, out=px)
    np.add.accumulate(py, axis=1, out=py)
    out = np.empty((N, K, 3))
    ends = slice(substeps, None, substeps)  # the pose after each period
    out[:, :, 0], out[:, :, 1], out[:, :, 2] = px[:, ends], py[:, ends], th[:, ends]
    return out


def rollout(x0: np.ndarray, u: np.ndarray, T: float, substeps: int = 1, exact: bool = False) -> np.ndarray:
    """Predict the poses ``x(1..K)`` from ``x0`` (3,) under inputs ``u`` (K, 2).

    Returns
    -------
    numpy.ndarray, shape (K, 3)
        RK4 predictions (or exact ones with ``exact=True``).
    """
    x0 = as_array("x0", x0, (3,))
    u = as_array("u", u, (None, 2))
    if not exact:
        return _rk4_rollout(x0, u, float(T) / int(substeps), int(substeps))
    out = np.empty((u.shape[0], 3))
    x = x0
    for k in range(u.shape[0]):
        x = exact_step(x, u[k], T)
        out[k] = x
    return out


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles to ``[-pi, pi)``."""
    return (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi


def casadi_rk4(T: float, substeps: int = 1) -> Any:
    """Return the CasADi function ``F(x, u) -> x+`` of ``substeps`` RK4 steps over ``T``.

    Parameters
    ----------
    T : float
        Sampling period, seconds (> 0).
    substeps : int
        RK4 steps per period (>= 1).

    Returns
    -------
    casadi.Function
        ``F(x (3,), u (2,)) -> x+ (3,)``, built from SX expressions.
    """
    import casadi as ca

    T = positive_float("T", T)
    substeps = positive_int("substeps", substeps)
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 2)

    def f(z: Any) -> Any:
        return ca.vertcat(u[0] * ca.cos(z[2]), u[0] * ca.sin(z[2]), u[1])

    h = T / substeps
    z = x
    for _ in range(substeps):
        k1 = f(z)
        k2 = f(z + h / 2 * k1)
        k3 = f(z + h / 2 * k2)
        k4 = f(z + h * k3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("unicycle_rk4", [x, u], [z], ["x", "u"], ["x_next"])
