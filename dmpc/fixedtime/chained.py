r"""Chained form of the unicycle and its dynamic extension (thesis 2.5, (2.47)-(2.49)).

The unicycle ``x' = v cos(theta), y' = v sin(theta), theta' = omega`` is mapped by
the classical transformation (2.47)

.. math::

    q_1 = \theta, \quad q_2 = x \sin\theta - y \cos\theta, \quad
    q_3 = x \cos\theta + y \sin\theta, \quad
    u_1 = \omega, \quad u_2 = v - q_2 \omega

onto the chained form (2.48) ``q1' = u1, q2' = q3 u1, q3' = u2``.  The dynamic
extension (2.49) makes the angular velocity a state, so the *chained state* used
by the controllers is

``z = (x1, x2, x3, x4) = (theta, omega, q2, q3)``

with ``x1' = x2, x2' = u1 + d1, x3' = x4 x2, x4' = u2 + d2``.  The chained input
``u1`` is the angular acceleration; the robot inputs are recovered as ``omega``
(the integrated state ``x2``) and ``v = u2 + q2 omega`` (SPEC section 6).

All functions are vectorised: leading axes (for instance ``(N,)`` agents or
``(K, N)`` samples of agents) are carried through unchanged.  Angles are in
radians and are *not* wrapped: ``theta`` is the continuous (unwrapped) heading,
because ``x1 = theta`` is a state of a double integrator.
"""

from __future__ import annotations

import numpy as np

from ..errors import DimensionError, ParameterError
from ..plants.kinematics import unicycle_rhs as kinematics_rhs

__all__ = [
    "chained_error",
    "chained_inputs",
    "chained_rhs",
    "chained_to_pose",
    "pose_to_chained",
    "robot_inputs",
    "unicycle_rhs",
]


def _last_axis(name: str, value: object, size: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be a numeric array with last axis {size}, got {value!r}") from exc
    if arr.ndim == 0 or arr.shape[-1] != size:
        raise DimensionError(f"{name} must have shape (..., {size}), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite")
    return arr


def _leading(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be numeric, got {value!r}") from exc
    try:
        arr = np.broadcast_to(arr, shape)
    except ValueError:
        raise DimensionError(f"{name} must broadcast to shape {shape}, got shape {arr.shape}") from None
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite")
    return arr


def pose_to_chained(pose: object, omega: object = 0.0) -> np.ndarray:
    """Map unicycle poses and angular velocities to chained states, (2.47) + (2.49).

    Parameters
    ----------
    pose : array_like, shape (..., 3)
        ``(x, y, theta)``: position in metres, heading in radians (unwrapped).
    omega : array_like, shape (...) or scalar, optional
        Angular velocity in rad/s (the dynamic-extension state). Default 0.

    Returns
    -------
    numpy.ndarray, shape (..., 4)
        Chained state ``(theta, omega, q2, q3)`` with
        ``q2 = x sin(theta) - y cos(theta)`` and ``q3 = x cos(theta) + y sin(theta)``.

    Raises
    ------
    DimensionError
        If ``pose`` does not end with an axis of length 3, or ``omega`` does not
        broadcast to ``pose.shape[:-1]``.
    ParameterError
        If an entry is not finite.
    """
    p = _last_axis("pose", pose, 3)
    w = _leading("omega", omega, p.shape[:-1])
    x, y, th = p[..., 0], p[..., 1], p[..., 2]
    s, c = np.sin(th), np.cos(th)
    return np.stack([th, w, x * s - y * c, x * c + y * s], axis=-1)


def chained_to_pose(z: object) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`pose_to_chained`.

    Parameters
    ----------
    z : array_like, shape (..., 4)
        Chained state ``(theta, omega, q2, q3)``.

    Returns
    -------
    pose : numpy.ndarray, shape (..., 3)
        ``(x, y, theta)`` with ``x = q2 sin(theta) + q3 cos(theta)`` and
        ``y = -q2 cos(theta) + q3 sin(theta)``.
    omega : numpy.ndarray, shape (...)
        Angular velocity (rad/s).

    Raises
    ------
    DimensionError
        If ``z`` does not end with an axis of length 4.
    ParameterError
        If an entry is not finite.
    """
    q = _last_axis("z", z, 4)
    th, w, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    s, c = np.sin(th), np.cos(th)
    return np.stack([q2 * s + q3 * c, -q2 * c + q3 * s, th], axis=-1), w.copy()


def chained_inputs(z: object, v: object, omega_dot: object) -> np.ndarray:
    """Chained inputs ``(u1, u2)`` of given robot commands, (2.47) with (2.49).

    Parameters
    ----------
    z : array_like, shape (..., 4)
        Chained state ``(theta, omega, q2, q3)``.
    v : array_like, shape (...)
        Linear velocity in m/s.
    omega_dot : array_like, shape (...)
        Angular acceleration in rad/s^2 (``u1`` of the dynamic extension).

    Returns
    -------
    numpy.ndarray, shape (..., 2)
        ``(u1, u2) = (omega_dot, v - q2 omega)``.

    Raises
    ------
    DimensionError, ParameterError
        On shape mismatch or non-finite entries.
    """
    q = _last_axis("z", z, 4)
    vv = _leading("v", v, q.shape[:-1])
    wd = _leading("omega_dot", omega_dot, q.shape[:-1])
    return np.stack([wd, vv - q[..., 2] * q[..., 1]], axis=-1)


def robot_inputs(z: object, u: object) -> tuple[np.ndarray, np.ndarray]:
    """Robot commands ``(v, omega)`` from a chained state and chained input.

    Parameters
    ----------
    z : array_like, shape (..., 4)
        Chained state ``(theta, omega, q2, q3)``.
    u : array_like, shape (..., 2)
        Chained input ``(u1, u2)``; ``u1`` (angular acceleration) does not enter
        ``v``, it is integrated into ``omega`` by the dynamic extension.

    Returns
    -------
    v : numpy.ndarray, shape (...)
        Linear velocity ``u2 + q2 omega`` (m/s).
    omega : numpy.ndarray, shape (...)
        Angular velocity, the state ``x2`` (rad/s).

    Raises
    ------
    DimensionError, ParameterError
        On shape mismatch or non-finite entries.
    """
    q = _last_axis("z", z, 4)
    uu = _last_axis("u", u, 2)
    if uu.shape[:-1] != q.shape[:-1]:
        raise DimensionError(f"u must have shape {(*q.shape[:-1], 2)}, got shape {uu.shape}")
    return uu[..., 1] + q[..., 2] * q[..., 1], q[..., 1].copy()


def chained_rhs(z: np.ndarray, u: np.ndarray, d: np.ndarray | None = None) -> np.ndarray:
    """Right-hand side of the extended chained form (2.49) / (2.62).

    No validation (this is the inner loop of the simulators).

    Parameters
    ----------
    z : numpy.ndarray, shape (..., 4)
        Chained state ``(x1, x2, x3, x4)``.
    u : numpy.ndarray, shape (..., 2)
        Chained input ``(u1, u2)``.
    d : numpy.ndarray, shape (..., 2), optional
        Matched disturbance ``(d1, d2)``; zero if omitted.

    Returns
    -------
    numpy.ndarray, shape (..., 4)
        ``(x2, u1 + d1, x4 x2, u2 + d2)``.
    """
    w = u if d is None else u + d
    return np.stack([z[..., 1], w[..., 0], z[..., 3] * z[..., 1], w[..., 1]], axis=-1)


def unicycle_rhs(pose: np.ndarray, v: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Unicycle kinematics (2.45)-(2.46), vectorised, no validation (:func:`dmpc.plants.kinematics.unicycle_rhs`).

    Parameters
    ----------
    pose : numpy.ndarray, shape (..., 3)
        ``(x, y, theta)``.
    v, omega : numpy.ndarray, shape (...)
        Linear (m/s) and angular (rad/s) velocity.

    Returns
    -------
    numpy.ndarray, shape (..., 3)
        ``(v cos(theta), v sin(theta), omega)``.
    """
    th = pose[..., 2]
    v, omega = np.broadcast_arrays(np.asarray(v, dtype=float), np.asarray(omega, dtype=float))
    return kinematics_rhs(pose, np.broadcast_to(np.stack([v, omega], axis=-1), (*th.shape, 2)))


def chained_error(pose: object, omega: object, pose_ref: object, omega_ref: object) -> np.ndarray:
    """Tracking error in chained coordinates, ``e = T(pose, omega) - T(pose_ref, omega_ref)`` (2.52).

    Parameters
    ----------
    pose, pose_ref : array_like, shape (..., 3)
        Actual and reference poses ``(x, y, theta)``.
    omega, omega_ref : array_like, shape (...)
        Actual and reference angular velocities (rad/s).

    Returns
    -------
    numpy.ndarray, shape (..., 4)
        ``(e1, e2, e3, e4)``; it is zero iff the poses and angular velocities
        coincide (the transform is a bijection for fixed ``theta``).

    Raises
    ------
    DimensionError, ParameterError
        On shape mismatch or non-finite entries.
    """
    return pose_to_chained(pose, omega) - pose_to_chained(pose_ref, omega_ref)
