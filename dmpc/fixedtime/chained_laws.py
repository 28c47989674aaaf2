r"""The controllers of the chained unicycles: tracking (2.54)-(2.56) and consensus (2.83)-(2.86).

Both have the two-phase structure of thesis 2.5-2.6: subsystem ``Sigma_1 = (e1, e2)`` (heading and
angular velocity) is a disturbed double integrator stabilised first by the sliding-mode law of
:mod:`dmpc.fixedtime.sliding_mode`; subsystem ``Sigma_2 = (e3, zeta)`` with ``zeta = e4 x_{2,ref}`` is
stabilised after ``T_s`` by dividing by the reference angular velocity (Assumptions 5/9:
``x_{2,ref} != 0``; where ``|x_{2,ref}| < x2_min`` a degraded law regulates ``e4`` only).

Each law is evaluated three ways, by the step ``h`` and the disturbance ``d`` it is given:
``h = 0`` the law at the sample (explicit, thesis Algorithms 5-6); ``h > 0`` with ``d`` the continuous
engine's step (Filippov sign multiplier landing on the surface); ``h > 0`` with ``d = None`` the held
input of the implicit Euler discretisation over the sample (:func:`~dmpc.fixedtime.sliding_mode.implicit_smc`).
These are the bodies of :meth:`UnicycleTracking.law <dmpc.fixedtime.UnicycleTracking.law>` and
:meth:`UnicycleProtocol.law <dmpc.fixedtime.UnicycleProtocol.law>`, which document the arguments.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .sliding_mode import _regularise, _sigma_closed, implicit_smc, surface_target

if TYPE_CHECKING:
    from .chained_consensus import UnicycleProtocol
    from .chained_tracking import UnicycleTracking

__all__ = ["consensus_law", "tracking_law"]


def tracking_law(
    p: UnicycleTracking,
    t: float,
    h: float,
    x: np.ndarray,
    xd: np.ndarray,
    xd_next: np.ndarray,
    d: np.ndarray | None,
    ud: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Chained inputs ``(u1, u2)`` (rows, 2) and the singular mask (rows,) of (2.54)-(2.56) for tracker ``p``."""
    g = p.gains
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


def consensus_law(
    p: UnicycleProtocol,
    t: float,
    h: float,
    x: np.ndarray,
    xh: np.ndarray,
    xh_next: np.ndarray,
    d: np.ndarray | None,
    xh2dot: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Chained inputs ``(u1, u2)`` (rows, 2) and the singular mask (rows,) of (2.83)-(2.86) for protocol ``p``."""
    g, n = p.gains, x.shape[0]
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
