r"""Fixed-time tracking and leader-follower consensus of unicycles in chained form (thesis 2.5-2.6).

Two protocols act on the extended chained form (2.49) of :mod:`dmpc.fixedtime.chained`
(state ``(theta, omega, q2, q3)``, input ``(u1, u2)``, matched disturbance ``(d1, d2)``):

* :class:`UnicycleTracking` -- one or several independent robots track a desired
  chained trajectory (2.50): controller (2.54)-(2.56), switching time ``T_s`` of
  Theorem 5 and settling bound ``T = 2 T_s`` (2.57).
* :class:`UnicycleProtocol` -- ``N`` followers on an undirected graph track a
  leader (2.61) they observe through the distributed fixed-time observer (2.66)
  with gains (2.68) (``T_o = 2 pi / eps``, (2.69)), controllers (2.83)-(2.86),
  switching time (2.87) and settling bound ``T = T_s + (T_s - T_o)``.

Both share the two-phase structure: subsystem ``Sigma_1 = (e1, e2)`` (heading and
angular velocity) is a disturbed double integrator stabilised first; subsystem
``Sigma_2 = (e3, zeta)`` with ``zeta = e4 x_{2,ref}`` is stabilised after
``T_s`` by dividing by the reference angular velocity (Assumptions 5/9:
``x_{2,ref} != 0``).

Corrections to the thesis (``literal=False``, the default; ``literal=True``
implements the equations as printed; see ``docs/fixedtime_unicycle.md``):

* In ``Sigma_2`` the disturbance enters the ``zeta`` dynamics multiplied by the
  reference angular velocity ((2.60): ``d2 x_{2,d}``; (2.93): ``x_{2,0}(d_2 -
  u_{2,0})``), so the sign gain must dominate ``|x_{2,ref}| d_max`` and not
  ``d_max``: the corrected laws use ``d_{2,max} |x_{2,d}|`` in (2.55) and
  ``b |hat x_{2,0}|`` in (2.85).
* (2.85) feeds forward ``e_4 d/dt hat x_{2,0}``, the derivative of a sliding-mode
  estimate; the corrected law dominates ``|e_4| u_{1,0}^{max}`` by the sign gain
  instead.
* (2.87) with the 2.6.2 gains gives ``T_s = 6 s`` and ``T = 11 s``, not the
  printed 4.5 s and 9 s; the bounds reported here are the formulas' values.

Numerics
--------
The laws are discontinuous and stiff.  In continuous time both classes plug
into the shared ODE engine :func:`dmpc.fixedtime.simulation.simulate` through a
per-run adapter that supplies the protocol-specific implicit pieces:

* observer: implicit Euler of the *coupled* set-valued observer (sign and
  quadratic terms, all followers at once, an exact active-set solve);
* controller: the sign multiplier is chosen so that the semi-implicit Euler
  step lands on the sliding surface when it can (Filippov equivalent control,
  Acary-Brogliato), the power terms are explicit.

With ``sample_period`` the robots are agents of :mod:`dmpc.fixedtime.agents`
in :func:`dmpc.simulate`, using the protocols' local laws
(:meth:`UnicycleProtocol.law`, :meth:`UnicycleTracking.law`):

* observer (consensus): the coupled implicit step approached by ``rounds``
  exchanges within the sample (:class:`~dmpc.strategies.ExchangeRounds`; each
  round a Jacobi sweep, implicit in the agent's own estimate and explicit in
  its neighbours' latest corrections), then the drift over the sample.  The
  sweeps contract like the averaging matrix ``D^-1 A`` (0.89 per round on the
  Fig. 2.2 stand-in graph), so the default :attr:`UnicycleProtocol.exchange_rounds`
  = 30 leaves ``0.89^30 = 3 %`` of the gap to the exact solve; ``rounds=1`` is
  one exchange per sample;
* controller (``scheme="implicit"``): the held input solves the implicit Euler
  discretisation of the *whole* closed-loop law (sign and power terms) over the
  sample period, from the nominal (disturbance-free) model; with
  ``scheme="explicit"`` it is the law evaluated at the sample (thesis Algorithms
  5-6), which chatters and, for large states, diverges at 10 Hz.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import DimensionError, GainConditionWarning, ParameterError
from ..validation import positive_float
from .bounds import di_observer_time, di_settling_bound, sqrt_comparison_time
from .chained import chained_to_pose
from .network import LeaderFollowerNetwork
from .result import FixedTimeResult
from .simulation import FixedTimeSystem
from .simulation import simulate as _engine_simulate

__all__ = ["STATE_NAMES", "SlidingGains", "UnicycleProtocol", "UnicycleTracking", "implicit_smc", "surface_target"]

STATE_NAMES = ["theta", "omega", "q2", "q3"]


# --------------------------------------------------------------------- helpers
def _sig(x: np.ndarray, p: float) -> np.ndarray:
    return np.sign(x) * np.abs(x) ** p


@dataclass(frozen=True)
class SlidingGains:
    """Gains of the nonsingular fixed-time sliding-mode law (2.55)-(2.56) / (2.83)-(2.86).

    Parameters
    ----------
    alpha1, beta1 : float
        Surface gains: ``s = q + sig(sig(q)^2 + alpha1 p + beta1 sig(p)^3)^(1/2)``.
    alpha2, beta2 : float
        Reaching gains: ``- sig(alpha2 s + beta2 sig(s)^3)^(1/2)``.
    """

    alpha1: float
    beta1: float
    alpha2: float
    beta2: float

    @property
    def phase_time(self) -> float:
        """Thesis bound of one phase, ``2/sqrt(a2) + 2/sqrt(b2) + 2 sqrt(2)/sqrt(a1) + 2 sqrt(2)/sqrt(b1)``."""
        return di_settling_bound(self.alpha1, self.beta1, self.alpha2, self.beta2, 0.0)

    @property
    def phase_time_tight(self) -> float:
        """Exact worst case of the comparison equations of the reaching and sliding phases."""
        return sqrt_comparison_time(self.alpha2, self.beta2) + sqrt_comparison_time(self.alpha1 / 2, self.beta1 / 2)

    def surface(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Sliding variable ``s(p, q)`` of (2.56)/(2.84)."""
        return q + _sig(_sig(q, 2.0) + self.alpha1 * p + self.beta1 * _sig(p, 3.0), 0.5)

    def q_star(self, p: np.ndarray) -> np.ndarray:
        """Velocity on the surface ``s = 0``: ``-sig((alpha1 p + beta1 sig(p)^3) / 2)^(1/2)`` (2.91)."""
        return -_sig((self.alpha1 * p + self.beta1 * _sig(p, 3.0)) / 2.0, 0.5)

    def psi(self, s: np.ndarray) -> np.ndarray:
        """Reaching term ``sig(alpha2 s + beta2 sig(s)^3)^(1/2)``."""
        return _sig(self.alpha2 * s + self.beta2 * _sig(s, 3.0), 0.5)

    def sign_gain(self, p: np.ndarray) -> np.ndarray:
        """State-dependent part ``(alpha1 + 3 beta1 p^2) / 2`` of the sign gain."""
        return (self.alpha1 + 3.0 * self.beta1 * p * p) / 2.0

    def to_dict(self) -> dict[str, float]:
        """Return the gains as a dict (for metadata)."""
        return {"alpha1": self.alpha1, "beta1": self.beta1, "alpha2": self.alpha2, "beta2": self.beta2}


def _bisect(f: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray, iters: int = 110) -> np.ndarray:
    """Root of the increasing function ``f`` in ``[lo, hi]`` (elementwise, ``f(lo) <= 0 <= f(hi)``)."""
    lo, hi = lo.copy(), hi.copy()
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        pos = f(mid) > 0
        hi = np.where(pos, mid, hi)
        lo = np.where(pos, lo, mid)
        if np.all(hi - lo <= 1e-15 * (np.abs(lo) + np.abs(hi)) + 1e-300):
            break
    return 0.5 * (lo + hi)


def surface_target(c: np.ndarray, r: np.ndarray | float, gains: SlidingGains) -> np.ndarray:
    """Velocity ``q`` with ``q = q_star(c + r q)``: the implicit landing point on ``s = 0``.

    With ``p = c + r q`` the position after the step, ``p = c + r q_star(p)`` is
    monotone in ``p``; in ``y = sqrt|p|`` it reads
    ``y^2 + r y sqrt((alpha1 + beta1 y^4)/2) = |c|``, solved by Newton from a
    lower bound (a few iterations, elementwise).

    Parameters
    ----------
    c : numpy.ndarray, shape (N,)
        Position reached with zero velocity at the end of the step.
    r : numpy.ndarray or float
        Coefficient of the end-of-step velocity in the position update (``>= 0``).
    gains : SlidingGains
        Surface gains.

    Returns
    -------
    numpy.ndarray, shape (N,)
        The velocity ``q``; ``p = c + r q`` lies on the sliding curve (2.91).
    """
    big_c = np.abs(c)
    r = np.broadcast_to(np.asarray(r, dtype=float), big_c.shape)
    a1, b1 = gains.alpha1, gains.beta1
    ra = r * math.sqrt(a1 / 2.0)
    y = 2.0 * big_c / (ra + np.sqrt(ra * ra + 4.0 * big_c) + 1e-300)  # root of y^2 + r sqrt(a1/2) y = |c|
    for _ in range(60):
        y4 = y**4
        sq = np.sqrt((a1 + b1 * y4) / 2.0)
        g = y * y + r * y * sq - big_c
        dg = 2.0 * y + r * (sq + b1 * y4 / sq)
        step = np.where(dg > 0, g / np.where(dg > 0, dg, 1.0), 0.0)
        y = np.maximum(y - step, 0.0)
        if np.all(np.abs(step) <= 1e-13 * y + 1e-300):
            break
    return -np.sign(c) * y * np.sqrt((a1 + b1 * y**4) / 2.0)


def implicit_smc(p: np.ndarray, q: np.ndarray, h: float, gains: SlidingGains, k: np.ndarray) -> np.ndarray:
    """Held acceleration of the implicitly discretised sliding-mode law over one sample.

    Solves, elementwise, for ``phi`` with ``q+ = q + h phi`` and the ZOH-exact
    ``p+ = p + h (q + q+) / 2``::

        phi in -k Sgn(s(p+, q+)) - psi(s(p+, q+))

    (``k`` explicit).  The map is monotone in ``q+``, so the solution is unique:
    on the surface if ``|(q_s - q)/h| <= k`` (``q_s`` the velocity that lands on
    ``s = 0``), otherwise on the branch ``s+ > 0`` or ``s+ < 0``.

    Parameters
    ----------
    p, q : numpy.ndarray, shape (N,)
        Position-like and velocity-like errors at the sample.
    h : float
        Sample period, seconds.
    gains : SlidingGains
        Surface and reaching gains.
    k : numpy.ndarray, shape (N,)
        Sign gain (``> 0``).

    Returns
    -------
    numpy.ndarray, shape (N,)
        ``phi`` to hold over ``[t_k, t_k + h)``.
    """
    c = p + 0.5 * h * q

    def surf(qn: np.ndarray) -> np.ndarray:
        return gains.surface(c + 0.5 * h * qn, qn)

    q_s = surface_target(c, 0.5 * h, gains)  # s(c + h q_s / 2, q_s) = 0
    phi = (q_s - q) / h
    hi_branch = phi < -k  # land with s+ > 0
    lo_branch = phi > k  # land with s+ < 0
    if np.any(hi_branch):

        def f_hi(qn: np.ndarray) -> np.ndarray:
            return (qn - q) / h + k + gains.psi(surf(qn))

        root = _bisect(f_hi, np.where(hi_branch, q_s, 0.0), np.where(hi_branch, q - h * k, 0.0))
        phi = np.where(hi_branch, (root - q) / h, phi)
    if np.any(lo_branch):

        def f_lo(qn: np.ndarray) -> np.ndarray:
            return (qn - q) / h - k + gains.psi(surf(qn))

        root = _bisect(f_lo, np.where(lo_branch, q + h * k, 0.0), np.where(lo_branch, q_s, 0.0))
        phi = np.where(lo_branch, (root - q) / h, phi)
    return phi


def _sigma_closed(a: np.ndarray, b: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Sign multiplier in [-1, 1] with ``a - b sigma = target`` when possible (``b > 0``)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        sig = (a - target) / b
    return np.clip(np.nan_to_num(sig, nan=0.0, posinf=1.0, neginf=-1.0), -1.0, 1.0)


def _regularise(x2: np.ndarray, x2_min: float) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(x2 with |x2| >= x2_min, singular mask)``."""
    sing = np.abs(x2) < x2_min
    s = np.where(x2 >= 0, 1.0, -1.0)
    return np.where(sing, s * x2_min, x2), sing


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


# ------------------------------------------------------------ observer (2.66)
def _implicit_component(h_mat: np.ndarray, q_mat: np.ndarray, c: np.ndarray, hr: float, hs: float) -> np.ndarray:
    """Solve ``x = c - hr mu - hs sig(H x)^2``, ``mu in Sgn(H x)`` for ``x`` (one observer component).

    In ``z = H x`` this is ``Q z + hs sig(z)^2 + hr mu = c`` with ``Q = H^-1``, the
    optimality condition of a strongly convex problem; solved by an active set
    on the zero pattern of ``z`` with Newton steps on the free part.
    """
    n = c.size
    if hr > 0 and np.all(np.abs(c) <= hr):
        return np.zeros(n)
    z0 = h_mat @ c
    free = np.ones(n, dtype=bool) if hr == 0 else np.abs(c) > hr
    s = np.sign(z0)
    s[s == 0] = 1.0
    z = np.zeros(n)
    for _ in range(4 * n + 10):
        idx = np.flatnonzero(free)
        z = np.zeros(n)
        if idx.size:
            qf = q_mat[np.ix_(idx, idx)]
            r = c[idx] - hr * s[idx]
            zf = np.linalg.solve(qf, r)
            for _ in range(100):
                g = qf @ zf + hs * zf * np.abs(zf) - r
                step = np.linalg.solve(qf + np.diag(2.0 * hs * np.abs(zf)), g)
                f0 = 0.5 * zf @ qf @ zf + hs * np.abs(zf) @ (zf * zf) / 3.0 - r @ zf
                t = 1.0
                while t > 1e-12:
                    zn = zf - t * step
                    if 0.5 * zn @ qf @ zn + hs * np.abs(zn) @ (zn * zn) / 3.0 - r @ zn <= f0 + 1e-15 * abs(f0):
                        break
                    t *= 0.5
                zf = zf - t * step
                if np.max(np.abs(t * step)) <= 1e-13 * (1.0 + np.max(np.abs(zf))):
                    break
            z[idx] = zf
        changed = False
        wrong = free & (np.sign(z) != s)
        if np.any(wrong):
            free &= ~wrong
            changed = True
        zero = np.flatnonzero(~free)
        if zero.size and hr > 0:
            mu = (c[zero] - q_mat[zero] @ z) / hr
            viol = np.abs(mu) > 1.0 + 1e-12
            if np.any(viol):
                free[zero[viol]] = True
                s[zero[viol]] = np.sign(mu[viol])
                changed = True
        if not changed:
            break
    return q_mat @ z


# ------------------------------------------------------------ chained dynamics
def _u2_applied(x: np.ndarray, u2: np.ndarray, v_max: float | None) -> np.ndarray:
    """Chained input ``u2`` after the plant's speed cap ``|v| = |u2 + q2 omega| <= v_max`` (rows,)."""
    if v_max is None:
        return u2
    drift = x[:, 2] * x[:, 1]
    return np.clip(u2 + drift, -v_max, v_max) - drift


def chained_leader_rhs(x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
    """Leader / reference dynamics (2.49) without disturbance: ``(x2, u1, x4 x2, u2)``; ``x0`` (4,), ``u0`` (2,)."""
    return np.array([x0[1], u0[0], x0[3] * x0[1], u0[1]])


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


# -------------------------------------------------------------- base adapter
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
        u2 = _u2_applied(x, u[:, 1], self.v_max)
        return np.column_stack([x[:, 1], u[:, 0] + d[:, 0], x[:, 3] * x[:, 1], u2 + d[:, 1]])

    def plant_step(self, t: float, h: float, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return self.p.plant_step(t, h, x, u, d)


# ------------------------------------------------------------------ tracking
class _TrackingAdapter(_ChainedAdapter):
    name = "unicycle-tracking"

    def __init__(self, proto: UnicycleTracking, N: int, leader_input: Callable):
        super().__init__(proto, N, leader_input)
        self.observer_time = 0.0

    def observer_rhs(self, t: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        u0 = np.asarray(self.leader_input(t), dtype=float)
        return np.column_stack([xhat[:, 1], np.full(self.N, u0[0]), xhat[:, 3] * xhat[:, 1], np.full(self.N, u0[1])])

    def observer_predict(self, t: float, h: float, xhat: np.ndarray) -> np.ndarray:
        self.xh_now = xhat
        return xhat

    def observer_correct(self, t: float, h: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return np.broadcast_to(x0, (self.N, 4)).copy()  # the reference is known exactly

    def default_xhat0(self, x0: np.ndarray, leader_x0: np.ndarray) -> np.ndarray:
        return np.broadcast_to(leader_x0, (self.N, 4)).copy()

    def communication(self) -> tuple[np.ndarray, np.ndarray]:
        """Independent robots: no follower links, every robot hears the reference."""
        return np.zeros((self.N, self.N)), np.ones(self.N)

    def sampled_controller(self, T: float, scheme: str, xhat0: np.ndarray | None = None) -> Any:
        from .agents import UnicycleTrackingAgent

        return UnicycleTrackingAgent(self.p, T, scheme, leader_input=self.leader_input)

    def control(self, t: float, x: np.ndarray, xhat: np.ndarray, rows: Any = None) -> np.ndarray:
        return self._law(t, 0.0, x, xhat, xhat, None)

    def control_implicit(
        self, t: float, h: float, x: np.ndarray, xhat_next: np.ndarray, d: np.ndarray, rows: Any = None
    ) -> np.ndarray:
        xd = self.xh_now if self.xh_now is not None else xhat_next
        return self._law(t, h, x, xd, xhat_next, d)

    def _law(
        self, t: float, h: float, x: np.ndarray, xd: np.ndarray, xd_next: np.ndarray, d: np.ndarray | None
    ) -> np.ndarray:
        u, sing = self.p.law(t, h, x, xd, xd_next, d, np.asarray(self.leader_input(t), dtype=float))
        self.singular_hits += int(np.any(sing))
        return u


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
        self.gains = SlidingGains(
            positive_float("alpha1", alpha1),
            positive_float("beta1", beta1),
            positive_float("alpha2", alpha2),
            positive_float("beta2", beta2),
        )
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
            on the surface); ``> 0`` with ``d = None``: sampled implicit, the held input
            solving the implicit Euler discretisation over ``h`` (:func:`implicit_smc`).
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
        p, g = self, self.gains
        n = x.shape[0]
        e = x - xd
        # Sigma_1
        k1 = g.sign_gain(e[:, 0]) + p.d_max[0]
        s1 = g.surface(e[:, 0], e[:, 1])
        psi1 = g.psi(s1)
        if h == 0.0:
            phi1 = -k1 * np.sign(s1) - psi1
        elif d is not None:
            a = x[:, 1] + h * (ud[0] + d[:, 0] - psi1) - xd_next[:, 1]
            target = surface_target(x[:, 0] + 0.5 * h * (x[:, 1] + xd_next[:, 1]) - xd_next[:, 0], 0.5 * h, g)
            phi1 = -k1 * _sigma_closed(a, h * k1, target) - psi1
        else:
            phi1 = implicit_smc(e[:, 0], e[:, 1], h, g, k1)
        u1 = ud[0] + phi1
        # Sigma_2
        if t < p.switching_time:
            u2 = np.full(n, p.u2_before)
            return np.column_stack([u1, u2]), np.zeros(n, dtype=bool)
        x2d, sing = _regularise(xd[:, 1], p.x2_min)
        zeta = e[:, 3] * x2d
        k2 = g.sign_gain(e[:, 2]) + p.d_max[1] * (1.0 if p.literal else np.abs(x2d))
        s2 = g.surface(e[:, 2], zeta)
        psi2 = g.psi(s2)
        ff = ud[1] - e[:, 3] * ud[0] / x2d
        kh = p.d_max[1] + p.hold_margin  # degraded law where x2d ~ 0: e4 -> 0 only
        if h == 0.0:
            phi2 = -k2 * np.sign(s2) - psi2
            hold = -kh * np.sign(e[:, 3])
        elif d is not None:
            x2n = np.where(sing, x2d, xd_next[:, 1])
            a = x2n * (x[:, 3] + h * (ff - psi2 / x2d + d[:, 1]) - xd_next[:, 3])
            b = h * k2 * x2n / x2d
            x2p = x[:, 1] + h * (u1 + d[:, 0])  # angular velocity after the step
            c3 = x[:, 2] - xd_next[:, 2] + 0.5 * h * (x[:, 3] * x[:, 1] + x2p * xd_next[:, 3])
            target = surface_target(c3, np.maximum(0.5 * h * x2p / x2n, 0.0), g)
            sig2 = np.where(b > 0, _sigma_closed(a, np.where(b > 0, b, 1.0), target), np.sign(s2))
            phi2 = -k2 * sig2 - psi2
            a4 = x[:, 3] + h * (ud[1] + d[:, 1]) - xd_next[:, 3]
            hold = -kh * _sigma_closed(a4, h * kh, np.zeros(n))
        else:
            phi2 = implicit_smc(e[:, 2], zeta, h, g, k2)
            hold = -kh * np.clip(e[:, 3] / (h * kh), -1.0, 1.0)
        u2 = np.where(sing, ud[1] + hold, ff + phi2 / x2d)
        return np.column_stack([u1, u2]), sing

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


# ------------------------------------------------------------------ consensus
class _ConsensusAdapter(_ChainedAdapter):
    name = "unicycle-consensus"

    def __init__(self, proto: UnicycleProtocol, leader_input: Callable):
        super().__init__(proto, proto.net.N, leader_input)
        self.net = proto.net
        self.observer_time = proto.observer_time
        self.exchange_rounds = proto.exchange_rounds
        self._hinv = np.linalg.inv(proto.net.H)

    def observer_rhs(self, t: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return self.p.observer_rate(xhat, self.p.net.disagreement(xhat, x0))

    def observer_predict(self, t: float, h: float, xhat: np.ndarray) -> np.ndarray:
        self.xh_now = xhat
        return self.p.observer_predict(t, h, xhat)

    def observer_correct(self, t: float, h: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        hm = self.p.net.H
        out = np.empty_like(xhat)
        for k in range(4):
            c = xhat[:, k] - x0[k]
            out[:, k] = x0[k] + _implicit_component(hm, self._hinv, c, h * self.p.rho[k], h * self.p.sigma[k])
        return out

    def sampled_controller(self, T: float, scheme: str, xhat0: np.ndarray | None = None) -> Any:
        from .agents import UnicycleConsensusAgent

        return UnicycleConsensusAgent(self.p, T, scheme, xhat0=xhat0)

    def control(self, t: float, x: np.ndarray, xhat: np.ndarray, rows: Any = None) -> np.ndarray:
        return self._law(t, 0.0, x, xhat, xhat, None)

    def control_implicit(
        self, t: float, h: float, x: np.ndarray, xhat_next: np.ndarray, d: np.ndarray, rows: Any = None
    ) -> np.ndarray:
        xh = self.xh_now if self.xh_now is not None else xhat_next
        return self._law(t, h, x, xh, xhat_next, d)

    def _law(
        self, t: float, h: float, x: np.ndarray, xh: np.ndarray, xh_next: np.ndarray, d: np.ndarray | None
    ) -> np.ndarray:
        # x_hat_2 derivative for the literal feed-forward of (2.85)
        xh2dot = np.zeros(self.N) if h == 0 else (xh_next[:, 1] - xh[:, 1]) / h
        u, sing = self.p.law(t, h, x, xh, xh_next, d, xh2dot)
        self.singular_hits += int(np.any(sing))
        return u


class UnicycleProtocol(_ChainedDynamics):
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
        the module docstring and ``docs/fixedtime_unicycle.md``).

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
        self.gains = SlidingGains(
            positive_float("alpha1", alpha1),
            positive_float("beta1", beta1),
            positive_float("alpha2", alpha2),
            positive_float("beta2", beta2),
        )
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
        lmin, lmax, n = net.lambda_min, net.lambda_max, net.N
        kappa = math.sqrt(lmax / (2 * lmin))
        if eps is not None:
            if rho is not None or sigma is not None:
                raise ParameterError("give either eps or (rho, sigma), not both")
            self.eps_design = positive_float("eps", eps)
            base = self.eps_design * kappa
            self.rho = np.array([base, self.u0_max[0] + base, base, self.u0_max[1] + base])
            self.sigma = np.full(4, self.eps_design * math.sqrt(n) / (2 * lmin) ** 1.5)
        else:
            if rho is None or sigma is None:
                raise ParameterError("give eps (gains (2.68)) or both rho and sigma")
            self.eps_design = None
            self.rho = self._gain_vector("rho", rho)
            self.sigma = self._gain_vector("sigma", sigma)
        self._check_observer()
        self.observer_time = di_observer_time(self.eps) if self.eps > 0 else math.inf
        self.switching_time = self.observer_time + self.gains.phase_time
        self.settling_bound = self.switching_time + self.gains.phase_time
        self.settling_bound_tight = self.switching_time + self.gains.phase_time_tight
        self.static_gain_messages = self.check_gains(strict=self.strict)

    @staticmethod
    def _gain_vector(name: str, value: object) -> np.ndarray:
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            arr = np.full(4, float(arr))
        if arr.shape != (4,):
            raise DimensionError(f"{name} must be a scalar or have shape (4,), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise ParameterError(f"{name} must be finite and > 0, got {arr.tolist()}")
        return arr

    def _check_observer(self) -> None:
        """Certified ``eps`` of the observer gains (proof of Theorem 6)."""
        lmin, lmax, n = self.net.lambda_min, self.net.lambda_max, self.net.N
        net_rho = self.rho - np.array([0.0, self.u0_max[0], 0.0, self.u0_max[1]])
        # sign term: rho' ||H e||_1 >= rho' sqrt(2 lambda_min) V^(1/2); quadratic: sigma (2 lambda_min)^1.5 / sqrt(N)
        eps_sign = math.sqrt(2 * lmin) * float(net_rho.min())
        eps_pow = float(self.sigma.min()) * (2 * lmin) ** 1.5 / math.sqrt(n)
        self.eps = min(eps_sign, eps_pow)
        if self.eps <= 0:
            k = int(np.argmin(net_rho))
            _gain_issue(
                f"observer (2.68): rho[{k}] = {self.rho[k]:.4g} must exceed the leader-input bound "
                f"{self.rho[k] - net_rho[k]:.4g} (short by {-net_rho[k]:.4g}); the estimate cannot follow the leader",
                self.strict,
            )
        if self.eps_design is not None and self.eps < self.eps_design * (1 - 1e-12):
            _gain_issue(
                f"observer gains (2.68) certify only eps = {self.eps:.4g} < eps = {self.eps_design:.4g} because "
                f"lambda_max(L+B) = {lmax:.4g} < 1; T_o is {2 * math.pi / max(self.eps, 1e-300):.4g} s, not "
                f"{2 * math.pi / self.eps_design:.4g} s",
                self.strict,
            )

    # ------------------------------------------------------------- local laws (one or all followers)
    @property
    def N(self) -> int:
        """Number of followers."""
        return self.net.N

    def observer_rate(self, xhat: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Right-hand side of (2.66) from the local disagreement ``y`` (rows, 4): drift + ``rho sign + sigma sig^2``."""
        corr = self.rho * np.sign(y) + self.sigma * _sig(y, 2.0)
        drift = np.column_stack([xhat[:, 1], np.zeros(xhat.shape[0]), xhat[:, 3] * xhat[:, 1], np.zeros(xhat.shape[0])])
        return drift + corr

    def observer_gains(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-component sign and power gains ``(rho, sigma)`` of (2.66), each of shape (4,)."""
        return self.rho.copy(), self.sigma.copy()

    def observer_predict(self, t: float, h: float, xhat: np.ndarray) -> np.ndarray:
        """Drift of (2.66) over ``h``: ``xhat1 += h xhat2``, ``xhat3 += h xhat4 xhat2`` (rows, 4)."""
        out = xhat.copy()
        with np.errstate(over="ignore", invalid="ignore"):
            out[:, 0] += h * xhat[:, 1]
            out[:, 2] += h * xhat[:, 3] * xhat[:, 1]
        return out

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
        p, g, n = self, self.gains, x.shape[0]
        e = x - xh
        u1 = np.zeros(n)
        u2 = np.zeros(n)
        if t >= p.observer_time:
            k1 = g.sign_gain(e[:, 0]) + p.a
            s1 = g.surface(e[:, 0], e[:, 1])
            psi1 = g.psi(s1)
            if h == 0.0:
                u1 = -k1 * np.sign(s1) - psi1
            elif d is not None:
                a = x[:, 1] + h * (d[:, 0] - psi1) - xh_next[:, 1]
                target = surface_target(x[:, 0] + 0.5 * h * (x[:, 1] + xh_next[:, 1]) - xh_next[:, 0], 0.5 * h, g)
                u1 = -k1 * _sigma_closed(a, h * k1, target) - psi1
            else:
                u1 = implicit_smc(e[:, 0], e[:, 1], h, g, k1)
        if t < p.switching_time:
            return np.column_stack([u1, u2]), np.zeros(n, dtype=bool)
        x2r, sing = _regularise(xh[:, 1], p.x2_min)
        phase3 = t > p.settling_bound and p.final_law == "sign"
        if phase3 or np.any(sing):
            # phase 3 of (2.85): u2 = -b sign(e4)  (also the degraded law where x_hat_2 ~ 0)
            if h == 0.0:
                hold = -p.b * np.sign(e[:, 3])
            elif d is not None:
                a4 = x[:, 3] + h * d[:, 1] - xh_next[:, 3]
                hold = -p.b * _sigma_closed(a4, np.full(n, h * p.b), np.zeros(n))
            else:
                hold = -p.b * np.clip(e[:, 3] / (h * p.b), -1.0, 1.0)
            if phase3:
                return np.column_stack([u1, hold]), sing
        else:
            hold = np.zeros(n)
        zeta = e[:, 3] * x2r
        if p.literal:
            k2 = g.sign_gain(e[:, 2]) + p.b
            ff = e[:, 3] * xh2dot
        else:
            k2 = g.sign_gain(e[:, 2]) + p.b * np.abs(x2r) + p.u0_max[0] * np.abs(e[:, 3])
            ff = np.zeros(n)
        s2 = g.surface(e[:, 2], zeta)
        psi2 = g.psi(s2)
        if h == 0.0:
            phi = -k2 * np.sign(s2) - psi2
        elif d is not None:
            x2n = np.where(sing, x2r, xh_next[:, 1])
            a = x2n * (x[:, 3] + h * (d[:, 1] - (ff + psi2) / x2r) - xh_next[:, 3])
            b = h * k2 * x2n / x2r
            x2p = x[:, 1] + h * (u1 + d[:, 0])
            c3 = x[:, 2] - xh_next[:, 2] + 0.5 * h * (x[:, 3] * x[:, 1] + x2p * xh_next[:, 3])
            target = surface_target(c3, np.maximum(0.5 * h * x2p / x2n, 0.0), g)
            sig2 = np.where(b > 0, _sigma_closed(a, np.where(b > 0, b, 1.0), target), np.sign(s2))
            phi = -k2 * sig2 - psi2
        else:
            phi = implicit_smc(e[:, 2], zeta, h, g, k2)
        u2 = (phi - ff) / x2r
        u2 = np.where(sing, hold, u2)
        return np.column_stack([u1, u2]), sing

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
