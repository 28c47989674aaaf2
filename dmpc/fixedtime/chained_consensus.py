r"""Observer-based fixed-time leader-follower consensus of chained-form unicycles, Theorems 6-7 (thesis 2.6).

:class:`UnicycleProtocol`: ``N`` followers on an undirected graph track a leader (2.61) they
observe through the distributed fixed-time observer (2.66) with gains (2.68) (``T_o = 2 pi / eps``,
(2.69); :mod:`dmpc.fixedtime.chained_observer`), controllers (2.83)-(2.86), switching time (2.87)
and settling bound ``T = T_s + (T_s - T_o)``.  ``Sigma_2`` needs ``x_{2,0} != 0`` (Assumption 9).

Corrections to the thesis (``literal=False``, the default; ``literal=True`` implements the
equations as printed; see ``docs/fixedtime_unicycle.md``):

* the disturbance enters the ``zeta`` dynamics as ``x_{2,0}(d_2 - u_{2,0})`` (2.93), so the
  corrected (2.85) uses ``b |hat x_{2,0}|`` in the sign gain;
* (2.85) feeds forward ``e_4 d/dt hat x_{2,0}``, the derivative of a sliding-mode estimate; the
  corrected law dominates ``|e_4| u_{1,0}^{max}`` by the sign gain instead;
* (2.87) with the 2.6.2 gains gives ``T_s = 6 s`` and ``T = 11 s``, not the printed 4.5 s and 9 s;
  the bounds reported here are the formulas' values.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import DimensionError, GainConditionWarning, ParameterError
from ..validation import positive_float
from .chained_adapters import _ConsensusAdapter
from .chained_laws import consensus_law
from .chained_observer import ChainedObserver
from .chained_system import _ChainedDynamics, _check_pair, _gain_issue, _post_process, _realised_peaks
from .network import LeaderFollowerNetwork
from .result import FixedTimeResult
from .simulation import simulate as _engine_simulate
from .sliding_mode import SlidingGains

__all__ = ["UnicycleProtocol"]


class UnicycleProtocol(ChainedObserver, _ChainedDynamics):
    r"""Observer-based fixed-time leader-follower consensus of chained-form unicycles, Theorems 6-7.

    Observer (2.66) with gains (2.68) (or explicit ``rho``, ``sigma``),
    controllers (2.83)-(2.86) (with ``gamma1 = alpha1``, ``mu1 = beta1`` in
    (2.86), the choice that makes the sign gain of (2.85) match its surface),
    switching time (2.87) ``T_s = T_o + D`` and settling bound ``T = T_s + D``,
    ``D = 2/sqrt(alpha2) + 2/sqrt(beta2) + 2 sqrt(2)/sqrt(alpha1) + 2 sqrt(2)/sqrt(beta1)``.

    Parameters
    ----------
    net : LeaderFollowerNetwork
        Undirected connected follower graph with leader pinning (Assumption 6).
    alpha1, beta1, alpha2, beta2 : float
        Positive controller gains (2.6.2: 5.12, 5.12, 2.56, 2.56).
    a, b : float
        Sign gains of (2.83) and (2.85); conditions (2.89) ``a >= d_{1,max} +
        u_{1,0}^{max}`` and (2.94) ``b >= d_{2,max} + u_{2,0}^{max}``.
    eps : float, optional
        Observer design parameter; gains from (2.68) and ``T_o = 2 pi / eps``.
        Give either ``eps`` or both ``rho`` and ``sigma``.
    u0_max : float or (2,) array_like
        Leader-input bounds ``(u_{1,0}^{max}, u_{2,0}^{max})`` (Assumption 7).
    d_max : float or (2,) array_like
        Disturbance bounds ``(d_{1,max}, d_{2,max})`` (Assumption 8).
    rho, sigma : float or (4,) array_like, optional
        Explicit observer gains (2.6.2: ``rho = (10, 10.1, 10, 10.5)``,
        ``sigma = 24``); the certified ``eps`` and ``T_o`` are then computed.
    literal : bool, optional
        ``True``: (2.85) as printed (sign gain ``(alpha1 + 3 beta1 e3^2 + 2 b)/2``,
        feed-forward ``e4 d/dt hat x_2``).  ``False`` (default): sign gain
        ``(alpha1 + 3 beta1 e3^2)/2 + b |hat x_2| + u_{1,0}^{max} |e4|``, which
        dominates the perturbation ``hat x_2 (d2 - u_{2,0}) + e4 u_{1,0}`` of
        (2.93) without differentiating the estimate.
    v_max : float, optional
        Plant saturation ``|v| <= v_max`` (m/s).
    x2_min : float, optional
        ``|hat x_2| < x2_min`` (Assumption 9 violated) switches ``u2`` to the
        ``-b sign(e4)`` law of the last phase of (2.85).  Default 1e-2.
    final_law : {"sign", "sliding"}, optional
        Law for ``t > T``: ``"sign"`` is the last branch of (2.85),
        ``u2 = -b sign(e4)``, which leaves ``e3`` uncontrolled (any residual
        ``e4``, e.g. from sampling, makes ``e3`` drift); ``"sliding"`` keeps the
        ``[T_s, T]`` branch active.
    strict : bool, optional
        Raise :class:`~dmpc.errors.ParameterError` instead of warning with
        :class:`~dmpc.errors.GainConditionWarning` when a gain condition fails.

    Attributes
    ----------
    rho, sigma : numpy.ndarray, shape (4,)
        Observer gains.
    eps : float
        Certified observer parameter: every stage satisfies
        ``V' <= -eps V^(1/2) - eps V^(3/2)``.
    observer_time : float
        ``T_o = 2 pi / eps`` (2.69).
    switching_time : float
        ``T_s`` (2.87).
    settling_bound : float
        ``T = T_s + D``; the last phase of (2.85) starts there.
    settling_bound_tight : float
        ``T_s`` plus the exact worst case of the ``Sigma_2`` comparison equations.
    exchange_rounds : int
        Default exchange rounds per sample of the sampled-data observer (30, see
        :mod:`dmpc.fixedtime.chained_observer` and ``docs/fixedtime_unicycle.md``).

    Raises
    ------
    ParameterError
        Non-positive gains or ``eps``, neither/both of ``eps`` and ``rho``/``sigma``,
        negative bounds; with ``strict=True`` also violated gain conditions.
    TypeError
        ``net`` is not a :class:`LeaderFollowerNetwork`.
    """

    #: Default exchange rounds per sample of the sampled-data observer (measured, ``docs/fixedtime_unicycle.md``).
    exchange_rounds = 30

    def __init__(
        self,
        net: LeaderFollowerNetwork,
        alpha1: float,
        beta1: float,
        alpha2: float,
        beta2: float,
        a: float,
        b: float,
        eps: float | None = None,
        u0_max: object = 0.0,
        d_max: object = 0.0,
        *,
        rho: object | None = None,
        sigma: object | None = None,
        literal: bool = False,
        v_max: float | None = None,
        x2_min: float = 1e-2,
        final_law: str = "sign",
        strict: bool = False,
    ) -> None:
        if not isinstance(net, LeaderFollowerNetwork):
            raise TypeError(f"net must be a LeaderFollowerNetwork, got {type(net).__name__}")
        self.net = net
        self.gains = SlidingGains.checked(alpha1, beta1, alpha2, beta2)
        self.a = positive_float("a", a)
        self.b = positive_float("b", b)
        self.u0_max = _check_pair("u0_max", u0_max)
        self.d_max = _check_pair("d_max", d_max)
        self.literal = bool(literal)
        self.strict = bool(strict)
        self.v_max = None if v_max is None else positive_float("v_max", v_max)
        self.x2_min = positive_float("x2_min", x2_min)
        if final_law not in ("sign", "sliding"):
            raise ParameterError(f"final_law must be 'sign' or 'sliding', got {final_law!r}")
        self.final_law = final_law
        self._design_observer(eps, rho, sigma)
        self.switching_time = self.observer_time + self.gains.phase_time
        self.settling_bound = self.switching_time + self.gains.phase_time
        self.settling_bound_tight = self.switching_time + self.gains.phase_time_tight
        self.static_gain_messages = self.check_gains(strict=self.strict)

    # ------------------------------------------------------------- local laws (one or all followers)
    @property
    def N(self) -> int:
        """Number of followers."""
        return self.net.N

    def law(
        self,
        t: float,
        h: float,
        x: np.ndarray,
        xh: np.ndarray,
        xh_next: np.ndarray,
        d: np.ndarray | None,
        xh2dot: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Evaluate the controllers (2.83)-(2.86) for the followers of the rows of ``x``.

        Parameters
        ----------
        t : float
            Time of the decision, seconds.
        h : float
            ``0``: the law at ``(x, xh)`` (explicit); ``> 0`` with ``d``: continuous-mode
            step (Filippov sign multiplier); ``> 0`` with ``d = None``: sampled implicit
            (held input from the implicit Euler discretisation over ``h``).
        x : numpy.ndarray, shape (rows, 4)
            Chained states.
        xh, xh_next : numpy.ndarray, shape (rows, 4)
            Estimates of the leader now and at the end of the step.
        d : numpy.ndarray, shape (rows, 2), or None
            Disturbance used by the continuous-mode step.
        xh2dot : numpy.ndarray, shape (rows,)
            Rate of the estimate ``hat x_2`` (the feed-forward of the printed (2.85), ``literal=True``).

        Returns
        -------
        u : numpy.ndarray, shape (rows, 2)
        singular : numpy.ndarray of bool, shape (rows,)
            Rows where ``|hat x_2| < x2_min`` used the degraded ``-b sign(e4)`` law.
        """
        return consensus_law(self, t, h, x, xh, xh_next, d, xh2dot)

    def describe(self) -> dict[str, Any]:
        """Parameters and bounds for the result metadata."""
        return {
            "protocol": "unicycle-consensus",
            **self.gains.to_dict(),
            "a": self.a,
            "b": self.b,
            "u0_max": self.u0_max.tolist(),
            "d_max": self.d_max.tolist(),
            "rho": self.rho.tolist(),
            "sigma": self.sigma.tolist(),
            "eps": self.eps,
            "eps_design": self.eps_design,
            "literal": self.literal,
            "v_max": self.v_max,
            "x2_min": self.x2_min,
            "final_law": self.final_law,
            "strict": self.strict,
            "network": self.net.to_dict(),
            "lambda_min": self.net.lambda_min,
            "lambda_max": self.net.lambda_max,
            "observer_time": self.observer_time,
            "switching_time": self.switching_time,
            "settling_bound": self.settling_bound,
            "remark1_bound": self.settling_bound_tight,
        }

    def check_gains(
        self,
        x20_max: float | None = None,
        d_peak: object = None,
        u0_peak: object = None,
        *,
        strict: bool | None = None,
        include_static: bool = True,
    ) -> list[str]:
        """Check (2.89), (2.94) and, after a run, the realised bounds.

        Parameters
        ----------
        x20_max : float, optional
            ``sup |x_{2,0}|`` of the leader over the run; with ``literal=True``,
            ``b`` must dominate ``x20_max (d_{2,max} + u_{2,0}^{max})`` ((2.93)).
        d_peak, u0_peak : (2,) array_like, optional
            Largest disturbance / leader input actually applied.
        strict : bool, optional
            Raise instead of warn (default: the constructor's ``strict``).
        include_static : bool, optional
            Also check (2.89) and (2.94) (already checked by the constructor).

        Returns
        -------
        list of str
            Messages of the violated inequalities (each names the inequality
            and the shortfall).
        """
        strict = self.strict if strict is None else strict
        msgs = []
        need_a = self.d_max[0] + self.u0_max[0]
        if include_static and self.a < need_a * (1 - 1e-12):
            msgs.append(f"(2.89): a = {self.a:.4g} < d_1max + u_10max = {need_a:.4g} (short by {need_a - self.a:.4g})")
        need_b = self.d_max[1] + self.u0_max[1]
        if include_static and self.b < need_b * (1 - 1e-12):
            msgs.append(f"(2.94): b = {self.b:.4g} < d_2max + u_20max = {need_b:.4g} (short by {need_b - self.b:.4g})")
        if self.literal and x20_max is not None and x20_max * need_b > self.b:
            need = x20_max * need_b
            msgs.append(
                f"(2.85) as printed: b = {self.b:.4g} must dominate sup|x_20| (d_2max + u_20max) = {need:.4g} "
                f"(short by {need - self.b:.4g}); use literal=False"
            )
        for label, peak, bound in (("d", d_peak, self.d_max), ("u0", u0_peak, self.u0_max)):
            if peak is None:
                continue
            pk = np.asarray(peak, dtype=float)
            for j in range(2):
                if pk[j] > bound[j] * (1 + 1e-9):
                    msgs.append(
                        f"{label}{j + 1} reached {pk[j]:.4g} > its bound {bound[j]:.4g} "
                        f"(short by {pk[j] - bound[j]:.4g}); the sign gains no longer dominate"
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
        rounds: int | None = None,
        **kwargs: Any,
    ) -> FixedTimeResult:
        """Simulate the followers, the leader and the observers.

        Parameters
        ----------
        x0 : array_like, shape (N, 4)
            Followers' initial chained states ``(theta, omega, q2, q3)``.
        leader_x0 : array_like, shape (4,)
            Leader initial chained state.
        t_final : float
            Horizon, seconds.
        leader_input : callable, optional
            ``u_0(t) -> (2,)``; default zero.
        disturbance : callable, optional
            ``d(t, x) -> (N, 2)`` with ``x`` the followers' chained states.
        xhat0 : array_like, shape (N, 4), optional
            Initial estimates; default each follower's own state.
        dt, sample_period, scheme : optional
            See :func:`dmpc.fixedtime.simulation.simulate` (``sample_period=0.1``:
            10 Hz sampled data with zero-order hold).
        rounds : int, optional
            Sampled mode: exchange rounds per sample approaching the coupled implicit
            observer step (default :attr:`exchange_rounds` = 30 with the implicit
            scheme; ``1`` is one exchange per sample).
        **kwargs
            Passed to the engine (``record_dt``, ``max_rel_change``, ``meta``...).

        Returns
        -------
        FixedTimeResult
            ``x`` (K, N, 4) chained states, ``x_leader`` (K, 4), ``x_hat`` (K, N, 4),
            ``u`` (K, N, 2) commanded chained inputs; ``extra`` holds ``pose``
            (K, N, 3), ``leader_pose`` (K, 3), ``v_cmd``, ``v`` (applied) and
            ``omega`` (K, N).

        Raises
        ------
        DimensionError, ParameterError
            Bad shapes, non-finite initial states, bad engine options.
        """
        n = self.net.N
        x = np.asarray(x0, dtype=float)
        if x.shape != (n, 4):
            raise DimensionError(f"x0 must have shape ({n}, 4), got shape {x.shape}")
        ui = leader_input if leader_input is not None else (lambda t: np.zeros(2))
        adapter = _ConsensusAdapter(self, ui)
        res = _engine_simulate(
            adapter, x, leader_x0, t_final, ui, disturbance, xhat0, dt, sample_period, scheme, rounds=rounds, **kwargs
        )
        _post_process(res, self.v_max)
        res.meta["singular_steps"] = adapter.singular_hits
        x20 = np.abs(res.x_leader[:, 1])
        u_peak, d_peak = _realised_peaks(res, leader_input, disturbance)
        res.meta["gain_messages"] = self.static_gain_messages + self.check_gains(
            float(np.nanmax(x20)), d_peak, u_peak, include_static=False
        )
        late = res.t >= self.switching_time
        if np.any(late) and float(np.nanmin(x20[late])) < self.x2_min:
            msg = (
                f"Assumption 9: |x_20| fell to {float(np.nanmin(x20[late])):.3g} < x2_min = {self.x2_min:g} "
                "after T_s; Sigma_2 used the degraded -b sign(e4) law there"
            )
            warnings.warn(msg, GainConditionWarning, stacklevel=2)
            res.meta["gain_messages"].append(msg)
        return res
