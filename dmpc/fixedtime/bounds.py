r"""Settling-time bounds of fixed-time stability (thesis 1.3.3, 2.3, 2.4).

* Lemma 2: ``V' <= -alpha V^p - beta V^q`` with ``0 < p < 1 < q`` gives
  ``T <= 1/(alpha (1-p)) + 1/(beta (q-1))`` (1.13).
* Remark 1: for ``p = 1 - 1/mu``, ``q = 1 + 1/mu`` (``mu > 1``) the tighter
  ``T <= pi mu / (2 sqrt(alpha beta))`` (1.14).
* Observers: ``T_o = pi/eps`` (2.10, single integrator) and ``T_o = 2 pi/eps``
  (2.26, double integrator): Remark 1 with ``alpha = beta = eps``, ``mu = 2``.
* Single-integrator protocol: ``T = T_o + pi/sqrt(alpha beta)`` (2.18); the
  comparison equation ``|e|' = -alpha |e|^2 - beta`` settles from any ``e(0)``
  within ``pi / (2 sqrt(alpha beta))`` (Remark 1 applied to ``V = e^2/2``),
  which is the tighter bound :func:`si_remark1_bound`.
* Double-integrator protocol: ``T = T_o + 2/sqrt(alpha2) + 2/sqrt(beta2) +
  2 sqrt(2)/sqrt(alpha1) + 2 sqrt(2)/sqrt(beta1)`` (2.37); each phase obeys
  ``V' <= -(a V + b V^3)^(1/2)``, whose exact worst case is
  ``B(1/4, 1/4) / (2 (a b)^(1/4))`` (:func:`sqrt_comparison_time`), the tighter
  bound :func:`di_tight_bound`.

All times are in seconds when the gains are in the units of the protocol.
"""

from __future__ import annotations

import math

from ..validation import positive_float

__all__ = [
    "SQRT_COMPARISON_CONSTANT",
    "di_observer_time",
    "di_settling_bound",
    "di_tight_bound",
    "lemma2_bound",
    "remark1_bound",
    "si_observer_time",
    "si_remark1_bound",
    "si_settling_bound",
    "sqrt_comparison_time",
]

#: ``int_0^inf dw / sqrt(w (1 + w^2)) = B(1/4, 1/4) / 2 = Gamma(1/4)^2 / (2 sqrt(pi))``.
SQRT_COMPARISON_CONSTANT: float = math.gamma(0.25) ** 2 / (2.0 * math.sqrt(math.pi))


def lemma2_bound(alpha: float, beta: float, p: float, q: float) -> float:
    """Settling-time bound (1.13) of Lemma 2 for ``V' <= -alpha V^p - beta V^q``.

    Parameters
    ----------
    alpha, beta : float
        Positive gains.
    p, q : float
        Exponents with ``0 < p < 1 < q``.

    Returns
    -------
    float
        ``1 / (alpha (1 - p)) + 1 / (beta (q - 1))``.

    Raises
    ------
    ParameterError
        Non-positive gains or exponents outside ``0 < p < 1 < q``.
    """
    alpha = positive_float("alpha", alpha)
    beta = positive_float("beta", beta)
    if not 0.0 < float(p) < 1.0:
        from ..errors import ParameterError

        raise ParameterError(f"p must satisfy 0 < p < 1, got {p!r}")
    if not float(q) > 1.0:
        from ..errors import ParameterError

        raise ParameterError(f"q must satisfy q > 1, got {q!r}")
    return 1.0 / (alpha * (1.0 - p)) + 1.0 / (beta * (q - 1.0))


def remark1_bound(alpha: float, beta: float, mu: float) -> float:
    """Tighter bound (1.14) of Remark 1: ``pi mu / (2 sqrt(alpha beta))``.

    Valid for ``V' <= -alpha V^(1 - 1/mu) - beta V^(1 + 1/mu)``, ``mu > 1``.

    Parameters
    ----------
    alpha, beta : float
        Positive gains.
    mu : float
        Exponent parameter, ``mu > 1``.

    Returns
    -------
    float
        The bound in seconds.

    Raises
    ------
    ParameterError
        Non-positive gains or ``mu <= 1``.
    """
    alpha = positive_float("alpha", alpha)
    beta = positive_float("beta", beta)
    mu = positive_float("mu", mu)
    if mu <= 1.0:
        from ..errors import ParameterError

        raise ParameterError(f"mu must be > 1, got {mu:g}")
    return math.pi * mu / (2.0 * math.sqrt(alpha * beta))


def si_observer_time(eps: float) -> float:
    """Observer convergence bound (2.10): ``T_o = pi / eps``.

    Parameters
    ----------
    eps : float
        Observer design parameter ``eps > 0`` (1/s).

    Returns
    -------
    float
        ``T_o`` in seconds.
    """
    return math.pi / positive_float("eps", eps)


def di_observer_time(eps: float) -> float:
    """Observer convergence bound (2.26): ``T_o = 2 pi / eps``.

    Parameters
    ----------
    eps : float
        Observer design parameter ``eps > 0`` (1/s).

    Returns
    -------
    float
        ``T_o`` in seconds.
    """
    return 2.0 * math.pi / positive_float("eps", eps)


def si_settling_bound(alpha: float, beta: float, observer_time: float) -> float:
    """Settling-time bound (2.18): ``T = T_o + pi / sqrt(alpha beta)``.

    Parameters
    ----------
    alpha, beta : float
        Controller gains of (2.17), positive.
    observer_time : float
        ``T_o >= 0`` in seconds.

    Returns
    -------
    float
        ``T`` in seconds.
    """
    alpha = positive_float("alpha", alpha)
    beta = positive_float("beta", beta)
    return positive_float("observer_time", observer_time, strict=False) + math.pi / math.sqrt(alpha * beta)


def si_remark1_bound(alpha: float, beta: float, observer_time: float) -> float:
    """Tighter single-integrator bound ``T_o + pi / (2 sqrt(alpha beta))``.

    ``V = e^2 / 2`` obeys ``V' <= -sqrt(2) beta V^(1/2) - 2 sqrt(2) alpha V^(3/2)``;
    Remark 1 with ``mu = 2`` gives ``pi / (2 sqrt(alpha beta))``, which is also
    the exact time of ``|e|' = -alpha |e|^2 - beta`` from ``|e(0)| = inf``.

    Parameters
    ----------
    alpha, beta : float
        Effective cubic-type and sign gains, positive.
    observer_time : float
        ``T_o >= 0`` in seconds.

    Returns
    -------
    float
        Bound in seconds.
    """
    alpha = positive_float("alpha", alpha)
    beta = positive_float("beta", beta)
    return positive_float("observer_time", observer_time, strict=False) + math.pi / (2.0 * math.sqrt(alpha * beta))


def di_settling_bound(alpha1: float, beta1: float, alpha2: float, beta2: float, observer_time: float) -> float:
    """Settling-time bound (2.37) of the double-integrator protocol.

    Parameters
    ----------
    alpha1, beta1 : float
        Sliding-surface gains of (2.36), positive.
    alpha2, beta2 : float
        Reaching-law gains of (2.35), positive.
    observer_time : float
        ``T_o >= 0`` in seconds.

    Returns
    -------
    float
        ``T_o + 2/sqrt(alpha2) + 2/sqrt(beta2) + 2 sqrt(2)/sqrt(alpha1) + 2 sqrt(2)/sqrt(beta1)``.
    """
    a1, b1 = positive_float("alpha1", alpha1), positive_float("beta1", beta1)
    a2, b2 = positive_float("alpha2", alpha2), positive_float("beta2", beta2)
    to = positive_float("observer_time", observer_time, strict=False)
    sliding = 2.0 * math.sqrt(2.0) * (1.0 / math.sqrt(a1) + 1.0 / math.sqrt(b1))
    return to + 2.0 / math.sqrt(a2) + 2.0 / math.sqrt(b2) + sliding


def sqrt_comparison_time(a: float, b: float) -> float:
    """Worst-case settling time of ``V' = -(a V + b V^3)^(1/2)`` over all ``V(0) > 0``.

    Parameters
    ----------
    a, b : float
        Positive gains.

    Returns
    -------
    float
        ``int_0^inf dV / sqrt(a V + b V^3) = B(1/4, 1/4) / (2 (a b)^(1/4))``; it is
        below Lemma 2's ``2/sqrt(a) + 2/sqrt(b)``.
    """
    a = positive_float("a", a)
    b = positive_float("b", b)
    return SQRT_COMPARISON_CONSTANT / (a * b) ** 0.25


def di_tight_bound(alpha1: float, beta1: float, alpha2: float, beta2: float, observer_time: float) -> float:
    """Tighter double-integrator bound from the exact comparison times of both phases.

    Reaching phase ``V4' <= -(alpha2 V4 + beta2 V4^3)^(1/2)`` and sliding phase
    ``V5' = -(alpha1/2 V5 + beta1/2 V5^3)^(1/2)`` ((2.40), (2.42)).

    Parameters
    ----------
    alpha1, beta1, alpha2, beta2 : float
        Positive gains of (2.35)-(2.36).
    observer_time : float
        ``T_o >= 0`` in seconds.

    Returns
    -------
    float
        ``T_o + sqrt_comparison_time(alpha2, beta2) + sqrt_comparison_time(alpha1/2, beta1/2)``.
    """
    to = positive_float("observer_time", observer_time, strict=False)
    return to + sqrt_comparison_time(alpha2, beta2) + sqrt_comparison_time(alpha1 / 2.0, beta1 / 2.0)
