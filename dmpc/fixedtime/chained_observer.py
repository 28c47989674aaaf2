r"""Distributed fixed-time observer (2.66) of the chained leader, gains (2.68), ``T_o = 2 pi / eps`` (2.69).

Each follower estimates the leader's chained state ``x_0 = (theta, omega, q2, q3)`` from its
local disagreement ``y_i = sum_j a_ij (xhat_j - xhat_i) + b_i (x_0 - xhat_i)``::

    xhat_i' = (xhat_2, 0, xhat_4 xhat_2, 0) + rho Sign(y_i) + sigma sig(y_i)^2

* :class:`ChainedObserver` -- the observer part of :class:`~dmpc.fixedtime.UnicycleProtocol`:
  the gains (2.68) from ``eps`` (or explicit ``rho``, ``sigma``), the ``eps`` they certify (proof of
  Theorem 6), the rate, the drift over a step;
* :func:`implicit_correction` -- the implicit Euler step of the *coupled* set-valued correction, all
  followers at once, one component at a time (an exact active-set solve; also the observer of
  :class:`~dmpc.fixedtime.BoundedUnicycleProtocol`).

With ``sample_period`` the coupled step is approached by exchange rounds within the sample
(:class:`~dmpc.strategies.ExchangeRounds`; each round a Jacobi sweep,
:func:`dmpc.fixedtime.signals.implicit_observer_step`).  The sweeps contract like the averaging
matrix ``D^-1 A`` (0.89 per round on the Fig. 2.2 stand-in graph), so the default
:attr:`~dmpc.fixedtime.UnicycleProtocol.exchange_rounds` = 30 leaves ``0.89^30 = 3 %`` of the gap to
the exact solve; ``rounds=1`` is one exchange per sample.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..errors import DimensionError, ParameterError
from ..validation import positive_float
from .bounds import di_observer_time
from .chained_system import _gain_issue
from .signals import sig

if TYPE_CHECKING:
    from .network import LeaderFollowerNetwork

__all__ = ["ChainedObserver", "implicit_correction"]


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


def implicit_correction(
    h_mat: np.ndarray, h_inv: np.ndarray, xhat: np.ndarray, x0: np.ndarray, h: float, rho: np.ndarray,
    sigma: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Implicit Euler step of the coupled correction ``xhat' = rho Sgn(y) + sigma sig(y)^2`` of all followers.

    Parameters
    ----------
    h_mat, h_inv : numpy.ndarray, shape (N, N)
        ``H = L + B`` of the network and its inverse.
    xhat : numpy.ndarray, shape (N, d)
        Estimates after the drift of the step.
    x0 : numpy.ndarray, shape (d,)
        Leader state at the end of the step.
    h : float
        Step, seconds.
    rho, sigma : numpy.ndarray, shape (d,)
        Sign and power gains per component.

    Returns
    -------
    numpy.ndarray, shape (N, d)
        The corrected estimates (each component solved exactly by ``_implicit_component``).
    """
    out = np.empty_like(xhat)
    for k in range(xhat.shape[1]):
        c = xhat[:, k] - x0[k]
        out[:, k] = x0[k] + _implicit_component(h_mat, h_inv, c, h * rho[k], h * sigma[k])
    return out


class ChainedObserver:
    """Observer (2.66) with gains (2.68) of the chained leader, the base of :class:`~dmpc.fixedtime.UnicycleProtocol`.

    Expects ``net`` (:class:`~dmpc.fixedtime.LeaderFollowerNetwork`), ``u0_max`` (shape (2,)) and
    ``strict`` on the instance before :meth:`_design_observer` runs.

    Attributes
    ----------
    rho, sigma : numpy.ndarray, shape (4,)
        Observer gains.
    eps_design : float or None
        The ``eps`` the gains (2.68) were designed for (``None`` for explicit gains).
    eps : float
        Certified observer parameter: every stage satisfies ``V' <= -eps V^(1/2) - eps V^(3/2)``.
    observer_time : float
        ``T_o = 2 pi / eps`` (2.69).
    """

    net: LeaderFollowerNetwork
    u0_max: np.ndarray
    strict: bool

    def _design_observer(self, eps: float | None, rho: object | None, sigma: object | None) -> None:
        """Set ``rho``, ``sigma`` from (2.68) with ``eps`` (or the explicit gains), then ``eps`` and ``T_o``."""
        lmin, lmax, n = self.net.lambda_min, self.net.lambda_max, self.net.N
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

    def observer_rate(self, xhat: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Right-hand side of (2.66) from the local disagreement ``y`` (rows, 4): drift + ``rho sign + sigma sig^2``."""
        corr = self.rho * np.sign(y) + self.sigma * sig(y, 2.0)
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
