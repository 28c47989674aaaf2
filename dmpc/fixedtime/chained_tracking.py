r"""Fixed-time trajectory tracking of unicycles in chained form, Theorem 5 (thesis 2.5).

:class:`UnicycleTracking`: one or several independent robots track a desired chained trajectory
(2.50): controller (2.54)-(2.56), switching time ``T_s`` of Theorem 5 and settling bound
``T = 2 T_s`` (2.57).  Subsystem ``Sigma_1 = (e1, e2)`` (heading and angular velocity) is a
disturbed double integrator stabilised first; subsystem ``Sigma_2 = (e3, zeta)`` with
``zeta = e4 x_{2,d}`` is stabilised after ``T_s`` by dividing by the reference angular velocity
(Assumption 5: ``x_{2,d} != 0``).

Correction to the thesis (``literal=False``, the default; ``literal=True`` implements (2.55) as
printed; see ``docs/fixedtime_unicycle.md``): in ``Sigma_2`` the disturbance enters the ``zeta``
dynamics multiplied by the reference angular velocity ((2.60): ``d2 x_{2,d}``), so the sign gain
must dominate ``d_{2,max} |x_{2,d}|`` and not ``d_{2,max}``.

Numerics: see :mod:`dmpc.fixedtime.unicycle` (continuous engine through
:mod:`dmpc.fixedtime.chained_adapters`; sampled data through
:class:`~dmpc.fixedtime.agents.UnicycleTrackingAgent`, with ``scheme="implicit"`` the held input of
:func:`~dmpc.fixedtime.sliding_mode.implicit_smc`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import DimensionError, ParameterError
from ..validation import positive_float
from .chained_adapters import _TrackingAdapter
from .chained_laws import tracking_law
from .chained_system import _ChainedDynamics, _check_pair, _gain_issue, _post_process, _realised_peaks, _validate_x0
from .result import FixedTimeResult
from .simulation import simulate as _engine_simulate
from .sliding_mode import SlidingGains

__all__ = ["UnicycleTracking"]


class UnicycleTracking(_ChainedDynamics):
    r"""Fixed-time trajectory tracking of a unicycle in chained form, Theorem 5 (2.54)-(2.57).

    Controller: ``u1 = u_{1,d} + phi1(e1, e2)`` and, for ``t >= T_s``,
    ``u2 = u_{2,d} - e4 u_{1,d} / x_{2,d} + phi2(e3, zeta4) / x_{2,d}`` with
    ``zeta4 = e4 x_{2,d}`` (``u2 = 1`` before ``T_s``, as printed in (2.54)), where
    ``phi`` are the sliding-mode laws (2.55) on the surfaces (2.56).

    Parameters
    ----------
    alpha1, beta1, alpha2, beta2 : float
        Positive gains of (2.55)-(2.56) (2.5.2 and 5.4: 20, 20, 10, 10).
    d_max : float or (2,) array_like
        Known bounds ``(d_{1,max}, d_{2,max})`` of the matched disturbances
        (Assumption 4); they enter the sign gains.
    literal : bool, optional
        ``False`` (default): sign gain of ``phi2`` is ``(alpha1 + 3 beta1 e3^2)/2 +
        d_{2,max} |x_{2,d}|`` (the disturbance reaches ``zeta4`` as ``d2 x_{2,d}``,
        (2.60)).  ``True``: as printed, ``(alpha1 + 3 beta1 e3^2 + 2 d_{2,max})/2``.
    v_max : float, optional
        Saturation of the linear velocity ``|v| <= v_max`` (m/s; Minilab 0.8),
        applied by the plant; default none.
    x2_min : float, optional
        Where ``|x_{2,d}| < x2_min`` (Assumption 5 violated) ``Sigma_2`` degrades
        to ``u2 = u_{2,d} - (d_{2,max} + hold_margin) sign(e4)`` (regulates the
        along-track error ``e4``; ``e3`` is uncontrollable there).  Default 1e-2 rad/s.
    hold_margin : float, optional
        Margin of that degraded law (default 1).
    u2_before : float, optional
        ``u2`` before ``T_s`` (the thesis prints 1).

    Attributes
    ----------
    switching_time : float
        ``T_s = 2/sqrt(alpha2) + 2/sqrt(beta2) + 2 sqrt(2)/sqrt(alpha1) + 2 sqrt(2)/sqrt(beta1)``.
    settling_bound : float
        ``T = 2 T_s`` (2.57).
    settling_bound_tight : float
        ``T_s`` plus the exact worst-case time of the ``Sigma_2`` comparison
        equations (never above ``settling_bound``).
    observer_time : float
        0 (the reference is known).

    Raises
    ------
    ParameterError
        Non-positive gains, negative or non-finite bounds, ``x2_min <= 0``.
    """

    def __init__(
        self,
        alpha1: float,
        beta1: float,
        alpha2: float,
        beta2: float,
        d_max: object = 0.0,
        *,
        literal: bool = False,
        v_max: float | None = None,
        x2_min: float = 1e-2,
        hold_margin: float = 1.0,
        u2_before: float = 1.0,
    ) -> None:
        self.gains = SlidingGains.checked(alpha1, beta1, alpha2, beta2)
        self.d_max = _check_pair("d_max", d_max)
        self.literal = bool(literal)
        self.v_max = None if v_max is None else positive_float("v_max", v_max)
        self.x2_min = positive_float("x2_min", x2_min)
        self.hold_margin = positive_float("hold_margin", hold_margin)
        self.u2_before = float(u2_before)
        if not np.isfinite(self.u2_before):
            raise ParameterError(f"u2_before must be finite, got {u2_before!r}")
        self.observer_time = 0.0
        self.switching_time = self.gains.phase_time
        self.settling_bound = 2.0 * self.switching_time
        self.settling_bound_tight = self.switching_time + self.gains.phase_time_tight

    def law(
        self,
        t: float,
        h: float,
        x: np.ndarray,
        xd: np.ndarray,
        xd_next: np.ndarray,
        d: np.ndarray | None,
        ud: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Evaluate (2.54)-(2.56) for the robots of the rows of ``x``.

        Parameters
        ----------
        t : float
            Time of the decision, seconds.
        h : float
            ``0``: the law evaluated at ``(x, xd)`` (explicit, thesis Algorithms 5-6);
            ``> 0`` with ``d``: continuous-mode step (Filippov sign multiplier landing
            on the surface); ``> 0`` with ``d = None``: sampled implicit, the held input solving
            the implicit Euler discretisation over ``h`` (:func:`~dmpc.fixedtime.sliding_mode.implicit_smc`).
        x : numpy.ndarray, shape (rows, 4)
            Chained states.
        xd, xd_next : numpy.ndarray, shape (rows, 4)
            Reference now and at the end of the step.
        d : numpy.ndarray, shape (rows, 2), or None
            Disturbance used by the continuous-mode step.
        ud : numpy.ndarray, shape (2,)
            Reference input ``u_d(t)``.

        Returns
        -------
        u : numpy.ndarray, shape (rows, 2)
            Chained inputs ``(u1, u2)``.
        singular : numpy.ndarray of bool, shape (rows,)
            Rows where ``|x_{2,d}| < x2_min`` switched ``Sigma_2`` to the degraded law.
        """
        return tracking_law(self, t, h, x, xd, xd_next, d, ud)

    def describe(self) -> dict[str, Any]:
        """Parameters and bounds for the result metadata."""
        return {
            "protocol": "unicycle-tracking",
            **self.gains.to_dict(),
            "d_max": self.d_max.tolist(),
            "literal": self.literal,
            "v_max": self.v_max,
            "x2_min": self.x2_min,
            "hold_margin": self.hold_margin,
            "u2_before": self.u2_before,
            "observer_time": 0.0,
            "switching_time": self.switching_time,
            "settling_bound": self.settling_bound,
            "remark1_bound": self.settling_bound_tight,
        }

    def check_gains(self, x2d_max: float | None = None, d_peak: object = None, *, strict: bool = False) -> list[str]:
        """Check the sign-gain conditions of Theorem 5 and report violations.

        Parameters
        ----------
        x2d_max : float, optional
            ``sup |x_{2,d}|`` over the run; with ``literal=True`` the printed gain
            ``d_{2,max}`` must dominate ``d_{2,max} x2d_max``.
        d_peak : (2,) array_like, optional
            Largest ``|d1|, |d2|`` actually applied; must not exceed ``d_max``.
        strict : bool, optional
            Raise :class:`~dmpc.errors.ParameterError` instead of warning.

        Returns
        -------
        list of str
            The messages (also issued as :class:`~dmpc.errors.GainConditionWarning`).
        """
        msgs = []
        if d_peak is not None:
            dp = np.asarray(d_peak, dtype=float)
            for j in range(2):
                if dp[j] > self.d_max[j] * (1 + 1e-9):
                    msgs.append(
                        f"Assumption 4: d{j + 1} reached {dp[j]:.4g} > d_max[{j}] = {self.d_max[j]:.4g} "
                        f"(short by {dp[j] - self.d_max[j]:.4g}); the sign gain no longer dominates"
                    )
        if self.literal and x2d_max is not None and x2d_max > 1.0:
            need = self.d_max[1] * x2d_max
            msgs.append(
                f"(2.55) as printed: the sign gain d_2max = {self.d_max[1]:.4g} must dominate "
                f"d_2max * sup|x_2d| = {need:.4g} (short by {need - self.d_max[1]:.4g}); use literal=False"
            )
        for msg in msgs:
            _gain_issue(msg, strict)
        return msgs

    def simulate(
        self,
        x0: object,
        leader_x0: object,
        t_final: float,
        leader_input: Callable[[float], Any] | None = None,
        disturbance: Callable[[float, np.ndarray], Any] | None = None,
        xhat0: object | None = None,
        dt: float | None = None,
        sample_period: float | None = None,
        scheme: str = "implicit",
        **kwargs: Any,
    ) -> FixedTimeResult:
        """Simulate one or several robots tracking the reference (2.50).

        Parameters
        ----------
        x0 : array_like, shape (4,) or (N, 4)
            Initial chained states ``(theta, omega, q2, q3)``; ``N`` rows are ``N``
            independent robots tracking the same reference.
        leader_x0 : array_like, shape (4,)
            ``x_d(0)``.
        t_final : float
            Horizon, seconds.
        leader_input : callable, optional
            ``u_d(t) -> (2,)``: ``(u_{1,d}, u_{2,d})``; default zero.
        disturbance : callable, optional
            ``d(t, x) -> (N, 2)`` with ``x`` the chained states (N, 4).
        xhat0 : ignored
            Present for the common signature (the reference is known).
        dt, sample_period, scheme : optional
            See :func:`dmpc.fixedtime.simulation.simulate`; ``sample_period=0.1``
            is the Minilab's 10 Hz.
        **kwargs
            Passed to the engine (``record_dt``, ``max_rel_change``, ``meta``...;
            ``rounds`` is accepted and changes nothing: the robots exchange nothing).

        Returns
        -------
        FixedTimeResult
            ``x`` (K, N, 4) chained states, ``x_leader`` (K, 4) the reference,
            ``x_hat`` the reference per robot, ``u`` (K, N, 2) commanded chained
            inputs; ``extra`` holds ``pose`` (K, N, 3), ``leader_pose`` (K, 3),
            ``v_cmd``, ``v`` (applied, after saturation) and ``omega`` (K, N).

        Raises
        ------
        DimensionError, ParameterError
            Bad shapes, non-finite initial states, bad engine options.
        """
        x = _validate_x0("x0", x0)
        xd0 = np.asarray(leader_x0, dtype=float)
        if xd0.shape != (4,):
            raise DimensionError(f"leader_x0 must have shape (4,), got shape {xd0.shape}")
        ui = leader_input if leader_input is not None else (lambda t: np.zeros(2))
        adapter = _TrackingAdapter(self, x.shape[0], ui)
        res = _engine_simulate(
            adapter,
            x,
            xd0,
            t_final,
            ui,
            disturbance,
            np.broadcast_to(xd0, x.shape),
            dt,
            sample_period,
            scheme,
            **kwargs,
        )
        _post_process(res, self.v_max)
        res.meta["singular_steps"] = adapter.singular_hits
        x2d_max = float(np.nanmax(np.abs(res.x_leader[:, 1])))
        _, d_peak = _realised_peaks(res, None, disturbance)
        res.meta["gain_messages"] = self.check_gains(x2d_max, d_peak)
        return res
