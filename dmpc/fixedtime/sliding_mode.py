r"""Nonsingular fixed-time sliding-mode law of the chained unicycles and its implicit discretisation.

The laws (2.55)-(2.56) (tracking, Theorem 5) and (2.83)-(2.86) (consensus, Theorems 6-7) stabilise a
disturbed double integrator ``p' = q, q' = phi + d`` on the surface (2.56)/(2.84)
``s = q + sig(sig(q)^2 + alpha1 p + beta1 sig(p)^3)^(1/2)`` (the surface (2.36) of the double-integrator
protocol, :func:`dmpc.fixedtime.double.sliding_surface`) with the reaching term
``- k Sgn(s) - sig(alpha2 s + beta2 sig(s)^3)^(1/2)``:

* :class:`SlidingGains` -- the gains, the surface, the reaching term and the phase time of one phase;
* :func:`implicit_smc` -- the held input of the implicit Euler discretisation over one sample (sampled
  data, ``scheme="implicit"``): sign and power terms implicit, unique by monotonicity;
* :func:`surface_target` -- the velocity that lands on ``s = 0`` at the end of a step (used by both the
  sampled law and the continuous engine's Filippov sign multiplier).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..validation import positive_float
from .bounded_sliding import _bisect
from .bounds import di_settling_bound, sqrt_comparison_time
from .double import sliding_surface
from .signals import sig

__all__ = ["SlidingGains", "implicit_smc", "surface_target"]

#: Stopping rule of the branch bisections of :func:`implicit_smc`: 110 halvings, relative tolerance 1e-15.
_BISECTION = {"iters": 110, "floor": 0.0, "tiny": 1e-300}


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
        return sliding_surface(p, q, self.alpha1, self.beta1)

    def q_star(self, p: np.ndarray) -> np.ndarray:
        """Velocity on the surface ``s = 0``: ``-sig((alpha1 p + beta1 sig(p)^3) / 2)^(1/2)`` (2.91)."""
        return -sig((self.alpha1 * p + self.beta1 * sig(p, 3.0)) / 2.0, 0.5)

    def psi(self, s: np.ndarray) -> np.ndarray:
        """Reaching term ``sig(alpha2 s + beta2 sig(s)^3)^(1/2)``."""
        return sig(self.alpha2 * s + self.beta2 * sig(s, 3.0), 0.5)

    def sign_gain(self, p: np.ndarray) -> np.ndarray:
        """State-dependent part ``(alpha1 + 3 beta1 p^2) / 2`` of the sign gain."""
        return (self.alpha1 + 3.0 * self.beta1 * p * p) / 2.0

    @classmethod
    def checked(cls, alpha1: float, beta1: float, alpha2: float, beta2: float) -> SlidingGains:
        """Return the gains after checking that each is finite and positive (:class:`~dmpc.errors.ParameterError`)."""
        return cls(
            positive_float("alpha1", alpha1),
            positive_float("beta1", beta1),
            positive_float("alpha2", alpha2),
            positive_float("beta2", beta2),
        )

    def to_dict(self) -> dict[str, float]:
        """Return the gains as a dict (for metadata)."""
        return {"alpha1": self.alpha1, "beta1": self.beta1, "alpha2": self.alpha2, "beta2": self.beta2}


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

        root = _bisect(f_hi, np.where(hi_branch, q_s, 0.0), np.where(hi_branch, q - h * k, 0.0), **_BISECTION)
        phi = np.where(hi_branch, (root - q) / h, phi)
    if np.any(lo_branch):

        def f_lo(qn: np.ndarray) -> np.ndarray:
            return (qn - q) / h - k + gains.psi(surf(qn))

        root = _bisect(f_lo, np.where(lo_branch, q + h * k, 0.0), np.where(lo_branch, q_s, 0.0), **_BISECTION)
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
