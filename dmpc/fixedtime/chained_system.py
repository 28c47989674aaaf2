"""The chained-form unicycle (2.49) as the fixed-time engine sees it: dynamics, checks and results.

Shared by :class:`~dmpc.fixedtime.chained_tracking.UnicycleTracking` and
:class:`~dmpc.fixedtime.chained_consensus.UnicycleProtocol` (state ``(theta, omega, q2, q3)``,
input ``(u1, u2)``, matched disturbance ``(d1, d2)``, :mod:`dmpc.fixedtime.chained`):

* :func:`chained_leader_rhs`, :func:`chained_plant_step` -- the leader/reference and the followers'
  exact step with held inputs and the plant's speed cap ``|v| <= v_max``;
* the per-run bridge to the continuous engine :func:`dmpc.fixedtime.simulation.simulate` that both
  protocols' adapters extend;
* the input checks, the gain-condition reports and the post-processing of a run (poses, speeds).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import DimensionError, GainConditionWarning, ParameterError
from .chained import chained_rhs, chained_to_pose
from .result import FixedTimeResult
from .simulation import FixedTimeSystem

if TYPE_CHECKING:
    from .chained_consensus import UnicycleProtocol
    from .chained_tracking import UnicycleTracking

__all__ = ["STATE_NAMES", "chained_leader_rhs", "chained_plant_step"]

STATE_NAMES = ["theta", "omega", "q2", "q3"]


def _check_pair(name: str, value: object) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be a pair of non-negative numbers, got {value!r}") from exc
    if arr.ndim == 0:
        arr = np.full(2, float(arr))
    if arr.shape != (2,):
        raise DimensionError(f"{name} must be a scalar or have shape (2,), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ParameterError(f"{name} must be finite and >= 0, got {arr.tolist()}")
    return arr


def _gain_issue(message: str, strict: bool) -> None:
    if strict:
        raise ParameterError(message)
    warnings.warn(message, GainConditionWarning, stacklevel=3)


def _realised_peaks(
    res: FixedTimeResult, leader_input: Callable | None, disturbance: Callable | None
) -> tuple[np.ndarray, np.ndarray]:
    """Largest ``|u_0|`` and ``|d|`` (per channel) along the recorded samples of ``res``."""
    u_peak = np.zeros(2)
    d_peak = np.zeros(2)
    with np.errstate(all="ignore"):
        for k in range(0, res.t.size, max(1, res.t.size // 2000)):
            if leader_input is not None:
                u_peak = np.fmax(u_peak, np.abs(np.asarray(leader_input(float(res.t[k])), dtype=float)).reshape(2))
            if disturbance is not None and np.all(np.isfinite(res.x[k])):
                d = np.broadcast_to(
                    np.asarray(disturbance(float(res.t[k]), res.x[k].copy()), dtype=float), res.x[k, :, :2].shape
                )
                d_peak = np.fmax(d_peak, np.abs(d).max(axis=0))
    return u_peak, d_peak


def _u2_applied(x: np.ndarray, u2: np.ndarray, v_max: float | None) -> np.ndarray:
    """Chained input ``u2`` after the plant's speed cap ``|v| = |u2 + q2 omega| <= v_max`` (rows,)."""
    if v_max is None:
        return u2
    drift = x[:, 2] * x[:, 1]
    return np.clip(u2 + drift, -v_max, v_max) - drift


def chained_leader_rhs(x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
    """Leader / reference dynamics (2.49) without disturbance: ``(x2, u1, x4 x2, u2)``; ``x0`` (4,), ``u0`` (2,)."""
    return chained_rhs(x0, u0)


def chained_plant_step(h: float, x: np.ndarray, u: np.ndarray, d: np.ndarray, v_max: float | None) -> np.ndarray:
    """Followers (2.49) integrated exactly over ``h`` seconds with ``u`` and ``d`` held.

    Parameters
    ----------
    h : float
        Step, seconds.
    x : numpy.ndarray, shape (rows, 4)
        Chained states ``(theta, omega, q2, q3)``.
    u, d : numpy.ndarray, shape (rows, 2)
        Commanded chained inputs and matched disturbances.
    v_max : float or None
        Speed cap applied to ``v = u2 + q2 omega`` (m/s).

    Returns
    -------
    numpy.ndarray, shape (rows, 4)
    """
    w1 = u[:, 0] + d[:, 0]
    w4 = _u2_applied(x, u[:, 1], v_max) + d[:, 1]
    x1, x2, x3, x4 = x.T
    # exact integration with inputs held over the step (also what the implicit controller predicts)
    return np.column_stack(
        [
            x1 + h * x2 + 0.5 * h * h * w1,
            x2 + h * w1,
            x3 + h * x4 * x2 + 0.5 * h * h * (x4 * w1 + x2 * w4) + h**3 * w1 * w4 / 3.0,
            x4 + h * w4,
        ]
    )


class _ChainedDynamics:
    """Leader and follower dynamics shared by both unicycle protocols (state (theta, omega, q2, q3), input (u1, u2))."""

    n = 4
    m = 2
    v_max: float | None = None

    def leader_rhs(self, t: float, x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
        """Leader (2.61) / reference (2.50): ``x0' = (x2, u1, x4 x2, u2)``."""
        return chained_leader_rhs(x0, u0)

    def plant_step(self, t: float, h: float, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Followers (2.49) over ``h`` with ``u``, ``d`` (rows, 2) held, exact, speed cap ``v_max`` applied."""
        return chained_plant_step(h, x, u, d, self.v_max)


class _ChainedAdapter(FixedTimeSystem):
    """Per-run bridge between a unicycle protocol and the continuous engine."""

    n = 4
    m = 2

    def __init__(self, proto: UnicycleTracking | UnicycleProtocol, N: int, leader_input: Callable):
        self.p = proto
        self.N = N
        self.leader_input = leader_input
        self.v_max = proto.v_max
        self.xh_now: np.ndarray | None = None
        self.singular_hits = 0

    def describe(self) -> dict[str, Any]:
        return self.p.describe()

    def leader_rhs(self, t: float, x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
        return self.p.leader_rhs(t, x0, u0)

    def plant_rhs(self, t: float, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return chained_rhs(x, np.column_stack([u[:, 0], _u2_applied(x, u[:, 1], self.v_max)]), d)

    def plant_step(self, t: float, h: float, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return self.p.plant_step(t, h, x, u, d)


def _validate_x0(name: str, value: object) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise DimensionError(f"{name} must have shape (4,) or (N, 4), got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite")
    return arr


def _post_process(res: FixedTimeResult, v_max: float | None) -> FixedTimeResult:
    """Add poses (K, N, 3), ``leader_pose`` (K, 3), ``omega`` (K, N) and the commands ``v_cmd``, ``v`` (K-1, N).

    ``v_cmd[k] = u2[k] + q2(t_k) omega(t_k)`` is the speed commanded at ``t_k``;
    ``v`` is it after the plant's cap ``|v| <= v_max``.
    """
    pose, omega = chained_to_pose(np.nan_to_num(res.x, nan=0.0, posinf=0.0, neginf=0.0))
    lpose, _ = chained_to_pose(np.nan_to_num(res.x_leader))
    x = res.x[: res.u.shape[0]]
    with np.errstate(all="ignore"):
        v_cmd = res.u[..., 1] + x[..., 2] * x[..., 1]
    v = v_cmd if v_max is None else np.clip(v_cmd, -v_max, v_max)
    res.extra.update(pose=pose, leader_pose=lpose, v_cmd=v_cmd, v=v, omega=omega)
    res.meta["state_names"] = STATE_NAMES
    res.meta["x_coordinates"] = "chained (theta, omega, q2, q3); poses in extra['pose']"
    return res
