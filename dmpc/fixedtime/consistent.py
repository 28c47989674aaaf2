r"""Consistent discretisation of the scalar fixed-time system ``x' = -sat(k1 sig(x)^(1/2) + k2 sig(x)^(3/2))``.

The first-order homogeneous law

.. math::

    \dot x = -\operatorname{sat}_{[-r_-, r_+]}\big(k_1 \lfloor x\rceil^{1/2} + k_2 \lfloor x\rceil^{3/2}\big)

(degree ``-1/2`` at the origin, ``+1/2`` at infinity; without the saturation it is
fixed-time stable with ``T(x_0) < pi / sqrt(k1 k2)``) is the along-path part of
the bounded unicycle law (:mod:`dmpc.fixedtime.pathframe`) and the scalar example
on which a discretisation can be checked exactly.  Polyakov, Efimov and Brogliato
("Consistent discretization of finite-time and fixed-time stable systems",
SIAM J. Control Optim. 57(1), 2019) call a discretisation *consistent* when the
discrete-time system keeps the finite-/fixed-time convergence of the continuous
one.  The three schemes here:

* :func:`fixed_time_flow` -- the exact flow over ``h`` in closed form: with
  ``y = sqrt|x|`` the unsaturated law reads ``y' = -(k1 + k2 y^2) / 2``, so
  ``y(t) = sqrt(k1/k2) tan(arctan(y0 sqrt(k2/k1)) - t sqrt(k1 k2) / 2)``; the
  saturated part is a constant-speed motion.  The discrete sequence
  ``x_{k+1} = Phi_h(x_k)`` *is* the continuous solution at the samples: it is
  exactly zero from the first sample after ``T(x_0)`` (:func:`fixed_time_settling`)
  and keeps the fixed-time bound.  This is the scheme the bounded law uses.
* :func:`implicit_euler_power` -- implicit (backward) Euler
  ``x+ + h (k1 sig(x+)^(1/2) + k2 sig(x+)^(3/2)) = x``: unconditionally stable and
  monotone, but ``x+ != 0`` for every ``x != 0`` (the map ``y + h k1 sqrt(y) + ...``
  is a bijection of ``(0, inf)``): it converges only asymptotically
  (super-linearly), it never reaches the origin.  This is what the implicit
  treatment of the *power* terms in the thesis laws does
  (:func:`~dmpc.fixedtime.sliding_mode.implicit_smc`); the set-valued sign term, by
  contrast, does land exactly (its resolvent is zero on ``|x| <= h g``,
  :func:`~dmpc.fixedtime.signals.implicit_sign_power`).
* :func:`explicit_euler_power` -- forward Euler: overshoots and chatters with an
  amplitude of order ``(k1 h)^2`` near the origin, and diverges from large
  ``|x|`` once ``h k2 sqrt|x| > 2``.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ..errors import ParameterError

#: Relative rounding within which the flow has reached the origin.
_EXACT = 1e-12

__all__ = [
    "explicit_euler_power",
    "fixed_time_flow",
    "fixed_time_settling",
    "implicit_euler_power",
    "saturation_level",
]


def _check_gains(k1: float, k2: float) -> tuple[float, float]:
    k1, k2 = float(k1), float(k2)
    if not (math.isfinite(k1) and k1 > 0):
        raise ParameterError(f"k1 must be finite and > 0, got {k1!r}")
    if not (math.isfinite(k2) and k2 >= 0):
        raise ParameterError(f"k2 must be finite and >= 0, got {k2!r}")
    return k1, k2


def saturation_level(k1: float, k2: float, rate: float) -> float:
    """Return ``|x|`` where ``k1 sqrt|x| + k2 |x|^(3/2) = rate``: the law is saturated beyond it.

    Parameters
    ----------
    k1, k2 : float
        Gains (``k1 > 0``, ``k2 >= 0``).
    rate : float
        Saturation level (``> 0``; ``inf``: never saturated).

    Returns
    -------
    float
        The level ``|x|`` (``inf`` for an infinite ``rate``).
    """
    k1, k2 = _check_gains(k1, k2)
    if math.isinf(rate):
        return math.inf
    if not rate > 0:
        raise ParameterError(f"rate must be > 0, got {rate!r}")
    return _level(k1, k2, float(rate))


@lru_cache(maxsize=256)
def _level(k1: float, k2: float, rate: float) -> float:
    y = rate / k1
    for _ in range(100):  # k1 y + k2 y^3 = rate, increasing and convex: Newton from above converges
        step = (k1 * y + k2 * y**3 - rate) / (k1 + 3.0 * k2 * y * y)
        y -= step
        if abs(step) <= 1e-15 * (1.0 + y):
            break
    return y * y


def _unsaturated_time(a: np.ndarray, k1: float, k2: float) -> np.ndarray:
    y = np.sqrt(a)
    if k2 == 0.0:
        return 2.0 * y / k1
    return 2.0 / math.sqrt(k1 * k2) * np.arctan(y * math.sqrt(k2 / k1))


def fixed_time_settling(
    x: object, k1: float, k2: float, rate_pos: float = math.inf, rate_neg: float = math.inf
) -> np.ndarray:
    """Exact settling time of ``x' = -sat_[-rate_neg, rate_pos](k1 sig(x)^(1/2) + k2 sig(x)^(3/2))``.

    Parameters
    ----------
    x : array_like
        Initial values (any shape).
    k1, k2 : float
        Gains (``k1 > 0``, ``k2 >= 0``).
    rate_pos, rate_neg : float, optional
        Largest speed towards zero from ``x > 0`` (the law is ``>= -rate_pos``...)
        and from ``x < 0``; default unbounded.

    Returns
    -------
    numpy.ndarray
        ``T(x)``, seconds (same shape as ``x``); ``< pi / sqrt(k1 k2)`` without saturation.
    """
    k1, k2 = _check_gains(k1, k2)
    x = np.asarray(x, dtype=float)
    a = np.abs(x)
    out = np.empty_like(a)
    for sgn, rate in ((1.0, rate_pos), (-1.0, rate_neg)):
        mask = (np.sign(x) == sgn) | ((x == 0) & (sgn > 0))
        if not np.any(mask):
            continue
        level = saturation_level(k1, k2, rate)
        aa = a[mask]
        cruise = np.where(aa > level, (aa - level) / rate if math.isfinite(rate) else 0.0, 0.0)
        out[mask] = cruise + _unsaturated_time(np.minimum(aa, level), k1, k2)
    return out


def fixed_time_flow(
    x: object, t: float, k1: float, k2: float, rate_pos: float = math.inf, rate_neg: float = math.inf
) -> np.ndarray:
    """Exact solution after ``t`` seconds of the saturated fixed-time law (see the module docstring).

    Parameters
    ----------
    x : array_like
        Values now (any shape).
    t : float
        Elapsed time, ``>= 0`` seconds.
    k1, k2 : float
        Gains (``k1 > 0``, ``k2 >= 0``).
    rate_pos, rate_neg : float, optional
        Speed limits towards zero from ``x > 0`` and from ``x < 0`` (``> 0``; default none).

    Returns
    -------
    numpy.ndarray
        ``Phi_t(x)``, same shape; exactly ``0`` once ``t >= T(x)`` (:func:`fixed_time_settling`).
    """
    k1, k2 = _check_gains(k1, k2)
    if not (math.isfinite(t) and t >= 0):
        raise ParameterError(f"t must be finite and >= 0, got {t!r}")
    x = np.asarray(x, dtype=float)
    out = np.zeros_like(x)
    for sgn, rate in ((1.0, rate_pos), (-1.0, rate_neg)):
        mask = np.sign(x) == sgn
        if not np.any(mask):
            continue
        a = np.abs(x[mask])
        level = saturation_level(k1, k2, rate)
        tc = np.where(a > level, (a - level) / rate if math.isfinite(rate) else 0.0, 0.0)
        rem = np.maximum(t - tc, 0.0)
        a_sat = np.where(t < tc, a - (rate if math.isfinite(rate) else 0.0) * t, np.minimum(a, level))
        y0 = np.sqrt(np.minimum(a, level))
        # the origin is reached at rem = T_loc exactly; within rounding of it the flow is zero
        if k2 == 0.0:
            y = y0 - 0.5 * k1 * rem
            y = np.where(y > _EXACT * y0, y, 0.0)
        else:
            r = math.sqrt(k1 / k2)
            ang0 = np.arctan(y0 / r)
            ang = ang0 - 0.5 * rem * math.sqrt(k1 * k2)
            y = np.where(ang > _EXACT * ang0, r * np.tan(np.maximum(ang, 0.0)), 0.0)
        out[mask] = sgn * np.where(t < tc, a_sat, y * y)
    return out


def implicit_euler_power(x: object, h: float, k1: float, k2: float) -> np.ndarray:
    """One implicit Euler step of ``x' = -(k1 sig(x)^(1/2) + k2 sig(x)^(3/2))`` (never exactly zero).

    Solves ``a+ + h (k1 sqrt(a+) + k2 a+^(3/2)) = |x|`` for ``a+ = |x+|`` (in ``y = sqrt(a+)``
    a cubic with one positive root, Newton from above).

    Parameters
    ----------
    x : array_like
        Values now.
    h : float
        Step, ``> 0`` seconds.
    k1, k2 : float
        Gains.

    Returns
    -------
    numpy.ndarray
        ``x+``, same shape and sign as ``x``.
    """
    k1, k2 = _check_gains(k1, k2)
    x = np.asarray(x, dtype=float)
    a = np.abs(x)
    y = np.sqrt(a)  # f(y) = y^2 + h k1 y + h k2 y^3 - a is convex increasing on y >= 0, f(sqrt a) >= 0
    for _ in range(200):
        f = y * y + h * k1 * y + h * k2 * y**3 - a
        df = 2.0 * y + h * k1 + 3.0 * h * k2 * y * y
        step = f / df
        y = np.maximum(y - step, 0.0)
        if np.all(np.abs(step) <= 1e-16 * (1.0 + y)):
            break
    return np.sign(x) * y * y


def explicit_euler_power(x: object, h: float, k1: float, k2: float) -> np.ndarray:
    """One forward Euler step of ``x' = -(k1 sig(x)^(1/2) + k2 sig(x)^(3/2))`` (chatters, may diverge).

    Parameters
    ----------
    x : array_like
        Values now.
    h : float
        Step, seconds.
    k1, k2 : float
        Gains.

    Returns
    -------
    numpy.ndarray
        ``x - h (k1 sig(x)^(1/2) + k2 sig(x)^(3/2))``.
    """
    k1, k2 = _check_gains(k1, k2)
    x = np.asarray(x, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):
        return x - h * np.sign(x) * (k1 * np.sqrt(np.abs(x)) + k2 * np.abs(x) ** 1.5)
