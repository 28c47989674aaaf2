r"""Bounded sliding-mode block: the thesis's nonsingular surface (2.56) with a saturated slope.

For a double integrator ``p' = q, q' = w + delta`` (``|delta| <= margin``) the thesis
uses (2.55)-(2.56)::

    s = q + sig(sig(q)^2 + alpha1 p + beta1 sig(p)^3)^(1/2)
    w = -(alpha1 + 3 beta1 p^2)/2 sign(s) - sig(alpha2 s + beta2 sig(s)^3)^(1/2)

whose input grows without bound with ``|p|`` and ``|s|``.  The bounded version
replaces ``g(p) = (alpha1 |p| + beta1 |p|^3) / 2`` by ``G(p) = sign(p) min(g(|p|), eta^2)``
and saturates the reaching term at ``Psi``::

    s = q + sig(sig(q)^2 + 2 G(p))^(1/2)
    w = -k(p) sign(s) - sat_Psi(sig(alpha2 s + beta2 sig(s)^3)^(1/2)),   k(p) = g'(min(|p|, p_bar)) + margin

with ``g(p_bar) = eta^2``.  On ``s = 0`` the motion is ``q = -sig(G(p))^(1/2)``: the
thesis's sliding dynamics (2.91) for ``|p| <= p_bar`` and the constant slope
``|q| = eta`` beyond.  Facts used by :mod:`dmpc.fixedtime.pathframe` (proofs in
``docs/fixedtime_unicycle.md``, section 7):

* ``|w| <= M = g'(p_bar) + margin + Psi`` everywhere (:attr:`BoundedSliding.input_bound`);
* ``|s|' <= -(k - margin) - sat_Psi(...)``: ``s = 0`` is reached in finite time and kept
  (the derivation of (2.88)-(2.90) holds with ``G' <= g'(p_bar)``);
* ``{|q| <= Q}`` is forward invariant for every ``Q >= eta``: the slope never exceeds
  ``max(|q(0)|, eta)``;
* on ``s = 0``, ``|p|`` decreases and reaches 0 after the distance
  :meth:`BoundedSliding.sliding_time` (``(|p| - p_bar)/eta`` of constant slope, then at most
  ``int_0^p_bar dp / sqrt(g(p))``, which is below the thesis's phase bound
  ``2 sqrt(2)/sqrt(alpha1) + 2 sqrt(2)/sqrt(beta1)``).

The held input of one sample solves the implicit discretisation (as
:func:`~dmpc.fixedtime.sliding_mode.implicit_smc`): ``q+ = q + h w``, ``p+ = p + h (q + q+)/2``,
``w in -k Sgn(s(p+, q+)) - sat_Psi(psi(s(p+, q+)))``; unique by monotonicity.
:meth:`BoundedSliding.terminal` adds the discrete finite-time completion: when
the origin is reachable in two held steps with ``|w| <= k - margin``, those steps
are taken and ``(p, q)`` is exactly zero two samples later (the implicit landing
alone converges to the origin but never reaches it, see
:mod:`dmpc.fixedtime.consistent`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import ParameterError

__all__ = ["BoundedSliding"]

#: Gauss-Legendre nodes and weights of :meth:`BoundedSliding.sliding_time` (the integrand is smooth).
_GAUSS = np.polynomial.legendre.leggauss(64)


def _bisect(
    f: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray, iters: int = 80, floor: float = 1.0,
    tiny: float = 0.0,
) -> np.ndarray:  # fmt: skip
    """Root of the increasing function ``f`` on ``[lo, hi]`` (elementwise, ``f(lo) <= 0 <= f(hi)``).

    Stops after ``iters`` halvings or once ``hi - lo <= 1e-15 (floor + |lo| + |hi|) + tiny`` everywhere
    (``floor = 1``: an absolute floor of 1e-15; ``floor = 0, tiny = 1e-300``: relative only).
    """
    lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        pos = f(mid) > 0
        hi = np.where(pos, mid, hi)
        lo = np.where(pos, lo, mid)
        if np.all(hi - lo <= 1e-15 * (floor + np.abs(lo) + np.abs(hi)) + tiny):
            break
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class BoundedSliding:
    """Gains of the bounded sliding block (see the module docstring).

    Parameters
    ----------
    alpha1, beta1 : float
        Surface gains (``alpha1 > 0``, ``beta1 >= 0``), units of ``q^2 / p`` and ``q^2 / p^3``.
    alpha2, beta2 : float
        Reaching gains (``> 0``, ``>= 0``).
    slope : float
        Saturation ``eta > 0`` of the sliding velocity ``|q|``.
    reach_cap : float
        Saturation ``Psi >= 0`` of the reaching term.
    margin : float
        Bound of the matched perturbation dominated by the sign gain (``>= 0``).

    Attributes
    ----------
    p_bar : float
        ``g(p_bar) = eta^2``: beyond it the sliding slope is constant.
    sign_gain_max : float
        ``g'(p_bar) + margin``.
    input_bound : float
        ``M = sign_gain_max + Psi``: ``|w| <= M``.
    """

    alpha1: float
    beta1: float
    alpha2: float
    beta2: float
    slope: float
    reach_cap: float
    margin: float
    p_bar: float = field(init=False)

    def __post_init__(self) -> None:
        for name, low in (("alpha1", 0.0), ("alpha2", 0.0), ("slope", 0.0)):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > low):
                raise ParameterError(f"{name} must be finite and > 0, got {value!r}")
        for name in ("beta1", "beta2", "reach_cap", "margin"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ParameterError(f"{name} must be finite and >= 0, got {value!r}")
        target = self.slope**2
        p = 2.0 * target / self.alpha1  # g(p) >= alpha1 p / 2: the root is below; Newton from above
        for _ in range(200):
            step = ((self.alpha1 * p + self.beta1 * p**3) / 2.0 - target) / (
                (self.alpha1 + 3.0 * self.beta1 * p * p) / 2.0
            )
            p -= step
            if abs(step) <= 1e-15 * (1.0 + p):
                break
        object.__setattr__(self, "p_bar", p)

    # ------------------------------------------------------------------ pieces
    @property
    def sign_gain_max(self) -> float:
        """``g'(p_bar) + margin``, the largest sign gain."""
        return (self.alpha1 + 3.0 * self.beta1 * self.p_bar**2) / 2.0 + self.margin

    @property
    def input_bound(self) -> float:
        """``M``: no input of the block exceeds it in magnitude."""
        return self.sign_gain_max + self.reach_cap

    def G(self, p: np.ndarray) -> np.ndarray:
        """Saturated ``sign(p) min(g(|p|), eta^2)``."""
        a = np.abs(p)
        return np.sign(p) * np.minimum((self.alpha1 * a + self.beta1 * a**3) / 2.0, self.slope**2)

    def sign_gain(self, p: np.ndarray) -> np.ndarray:
        """``k(p) = (alpha1 + 3 beta1 min(p^2, p_bar^2)) / 2 + margin``."""
        pc = np.minimum(np.abs(p), self.p_bar)
        return (self.alpha1 + 3.0 * self.beta1 * pc * pc) / 2.0 + self.margin

    def surface(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """``s(p, q) = q + sig(sig(q)^2 + 2 G(p))^(1/2)``."""
        w = np.sign(q) * q * q + 2.0 * self.G(p)
        return q + np.sign(w) * np.sqrt(np.abs(w))

    def q_star(self, p: np.ndarray) -> np.ndarray:
        """Velocity on ``s = 0``: ``-sig(G(p))^(1/2)`` (``|q_star| <= eta``)."""
        g = self.G(p)
        return -np.sign(g) * np.sqrt(np.abs(g))

    def reach(self, s: np.ndarray) -> np.ndarray:
        """Saturated reaching term ``sign(s) min(sqrt(alpha2 |s| + beta2 |s|^3), Psi)``."""
        a = np.abs(s)
        return np.sign(s) * np.minimum(np.sqrt(self.alpha2 * a + self.beta2 * a**3), self.reach_cap)

    def law(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Explicit (sampled) evaluation ``-k(p) sign(s) - sat_Psi(psi(s))``."""
        s = self.surface(p, q)
        return -self.sign_gain(p) * np.sign(s) - self.reach(s)

    # ------------------------------------------------------------------ implicit step
    def landing(self, p: np.ndarray, q: np.ndarray, h: np.ndarray) -> np.ndarray:
        """End velocity ``q+`` with ``s(p + h (q + q+)/2, q+) = 0`` (unique, in ``[-eta, eta]``).

        With ``c = p + h q / 2`` and ``r = h / 2`` the landing point ``p+ = c + r q_star(p+)``:
        on the constant slope (``|p+| >= p_bar``) ``p+ = c - r eta sign(c)``; on the thesis
        curve, in ``y = sqrt|p+|``, ``y^2 + r y sqrt((alpha1 + beta1 y^4) / 2) = |c|`` (Newton
        from a lower bound, monotone).
        """
        c = np.asarray(p, dtype=float) + 0.5 * h * np.asarray(q, dtype=float)
        r = 0.5 * np.broadcast_to(np.asarray(h, dtype=float), c.shape)
        a = np.abs(c)
        a1, b1 = self.alpha1, self.beta1
        ra = r * math.sqrt(a1 / 2.0)
        y = 2.0 * a / (ra + np.sqrt(ra * ra + 4.0 * a) + 1e-300)  # root of y^2 + r sqrt(a1/2) y = |c|: below the root
        for _ in range(60):
            y4 = y**4
            sq = np.sqrt((a1 + b1 * y4) / 2.0)
            g = y * y + r * y * sq - a
            dg = 2.0 * y + r * (sq + b1 * y4 / sq)
            step = g / dg
            y = np.maximum(y - step, 0.0)
            if np.all(np.abs(step) <= 1e-14 * y + 1e-300):
                break
        inner = -np.sign(c) * np.minimum(y * np.sqrt((a1 + b1 * y**4) / 2.0), self.slope)
        cruise = a - r * self.slope >= self.p_bar
        return np.where(cruise, -np.sign(c) * self.slope, inner)

    def step(self, p: object, q: object, h: object) -> np.ndarray:
        """Held input ``w`` of the implicit discretisation over ``h`` (elementwise, see the module docstring).

        Parameters
        ----------
        p, q : array_like
            Position-like and velocity-like errors now.
        h : array_like
            Step (``> 0``; in the unicycle law: the path distance of the sample).

        Returns
        -------
        numpy.ndarray
            ``w``, with ``|w| <= input_bound``.
        """
        p, q = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
        h = np.broadcast_to(np.asarray(h, dtype=float), p.shape)
        k = self.sign_gain(p)
        ql = self.landing(p, q, h)
        w = (ql - q) / h
        hi_branch = w < -k  # lands with s+ > 0
        lo_branch = w > k  # lands with s+ < 0

        def surf(qn: np.ndarray) -> np.ndarray:
            return self.surface(p + 0.5 * h * (q + qn), qn)

        if np.any(hi_branch):
            root = _bisect(lambda qn: (qn - q) / h + k + self.reach(surf(qn)),
                           np.where(hi_branch, ql, q), np.where(hi_branch, q - h * k, q))  # fmt: skip
            w = np.where(hi_branch, (root - q) / h, w)
        if np.any(lo_branch):
            root = _bisect(lambda qn: (qn - q) / h - k + self.reach(surf(qn)),
                           np.where(lo_branch, q + h * k, q), np.where(lo_branch, ql, q))  # fmt: skip
            w = np.where(lo_branch, (root - q) / h, w)
        return w

    def terminal(self, p: object, q: object, h: object) -> tuple[np.ndarray, np.ndarray]:
        """Two-step exact landing at the origin when it fits in the sign gain.

        With ``w_a = -p/h^2 - 3 q/(2 h)`` then ``w_b = p/h^2 + q/(2 h)`` held over two
        steps of ``h``, the double integrator is at ``(0, 0)`` exactly.

        Returns
        -------
        w : numpy.ndarray
            ``w_a`` (the input of this step).
        ok : numpy.ndarray of bool
            Where ``max(|w_a|, |w_b|) <= k(p) - margin`` (elsewhere use :meth:`step`).
        """
        p, q = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
        h = np.broadcast_to(np.asarray(h, dtype=float), p.shape)
        wa = -p / (h * h) - 1.5 * q / h
        wb = p / (h * h) + 0.5 * q / h
        ok = np.maximum(np.abs(wa), np.abs(wb)) <= self.sign_gain(p) - self.margin
        return wa, ok

    # ------------------------------------------------------------------ times
    def sliding_time(self, p: object) -> np.ndarray:
        """Exact duration (in the block's time unit) of the motion on ``s = 0`` from ``p`` to 0.

        ``(|p| - p_bar)^+ / eta + int_0^min(|p|, p_bar) dp / sqrt(g(p))``; with ``p = y^2`` the
        integral is ``int_0^sqrt(.) 2 sqrt(2) dy / sqrt(alpha1 + beta1 y^4)`` (Gauss-Legendre).
        """
        a = np.abs(np.asarray(p, dtype=float))
        cruise = np.maximum(a - self.p_bar, 0.0) / self.slope
        top = np.sqrt(np.minimum(a, self.p_bar))
        nodes, weights = _GAUSS
        y = 0.5 * (nodes[None, :] + 1.0) * top.reshape(-1, 1)
        integrand = 2.0 * math.sqrt(2.0) / np.sqrt(self.alpha1 + self.beta1 * y**4)
        inner = 0.5 * top.reshape(-1) * (integrand * weights[None, :]).sum(axis=1)
        return cruise + inner.reshape(a.shape)

    def to_dict(self) -> dict[str, float]:
        """Gains and derived constants (JSON-able)."""
        return {"alpha1": self.alpha1, "beta1": self.beta1, "alpha2": self.alpha2, "beta2": self.beta2,
                "slope": self.slope, "reach_cap": self.reach_cap, "margin": self.margin, "p_bar": self.p_bar,
                "input_bound": self.input_bound}  # fmt: skip
