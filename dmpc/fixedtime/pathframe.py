r"""Bounded fixed-time tracking law of a unicycle in the chained form of the path's own frame.

Why a new frame
---------------
The thesis's chained form (2.47) takes ``q1 = theta``: its generator input is the
turn rate, so a reference that drives straight (``omega_d = 0``) is a point where
the lateral error cannot be controlled (Assumption 5).  Here the chained form is
built on the reference's *path* (Samson's path frame): ``q1`` is the arc length
along the path, and the generator input is the along-path speed, whose reference
value ``v_d`` is never zero on the Minilab paths.  For a reference moving with
speed ``v_d(t) > 0`` along a line or a circle of curvature ``kappa = omega_d / v_d``
(the reference's *osculating circle*), with

* ``z1`` -- the arc length from the reference to the robot's projection on the
  path (the timing error; wrapped to ``(-pi/|kappa|, pi/|kappa|]`` on a circle),
* ``d`` -- the signed distance of the robot to the path (left positive),
* ``psi`` -- the robot's heading minus the path's tangent at the projection,
* ``m = 1 - kappa d`` (``|kappa| r`` on a circle: ``r`` the distance to its centre),

the unicycle ``x' = v cos theta, y' = v sin theta, theta' = omega`` reads exactly
(``s' = v cos psi / m`` the along-path speed)::

    z1' = v cos(psi) / m - v_d,      d' = v sin(psi),      psi' = omega - kappa v cos(psi) / m

i.e. the chained form (2.48) ``z1' = u1, d' = u1 z3, z3' = u2`` with ``z3 = m tan psi``.
Measured in the robot's own progress along the path, ``sigma' = v cos psi``, the
lateral part is an exact double integrator::

    dd / dsigma = tan(psi) =: q,       dq / dsigma = w       (omega = kappa v cos psi / m + v cos^3(psi) w)

Law (:class:`PathFrameLaw`)
---------------------------
*Sigma_1* (timing, in time): the along-path speed ``s' = v_d + phi1(z1)`` with the
saturated fixed-time law of :mod:`dmpc.fixedtime.consistent`; in a sample of ``h``
the target is its exact flow ``z1(t + h) = Phi_h(z1)``.  *Sigma_2* (lateral, in path
distance): ``w`` from the bounded sliding block (:class:`~dmpc.fixedtime.bounded_sliding.BoundedSliding`,
the thesis's (2.55)-(2.56) with the slope saturated at ``tan psi_c``), implicit
over the sample's path distance ``h v cos psi``.  The robot commands follow:
``v = (v_d + phi1) m / cos psi`` and ``omega`` above, then ``v`` is reduced until
``|omega| <= omega_max`` and clipped to ``[v_lo, v_max]``.  Two auxiliary modes
make it semi-global: *align* (turn in place until ``psi`` equals the slope of the
sliding curve at the current ``d``, so that the lateral block starts on its
surface) and *escape* (circles: drive out of the disc ``m < m_core`` around the
centre of curvature, where the path frame degenerates).

The settling bound with the limits in it and its assumptions are derived in
``docs/fixedtime_unicycle.md`` (section 7); :meth:`PathFrameLaw.settling_bound`
evaluates it, :meth:`PathFrameLaw.assumptions` checks the reference against it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import DimensionError, ParameterError
from .bounded_sliding import BoundedSliding
from .consistent import fixed_time_flow, fixed_time_settling

__all__ = ["MODES", "PathFrameLaw", "frenet_coordinates", "wrap_angle"]

#: Mode codes of :meth:`PathFrameLaw.command`.
MODES = {"track": 0, "align": 1, "escape": 2}
TRACK, ALIGN, ESCAPE = 0, 1, 2


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to ``[-pi, pi)``."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def frenet_coordinates(pose: object, ref: object, kappa_min: float = 1e-6) -> dict[str, np.ndarray]:
    """Path-frame coordinates of robots with respect to their references' osculating circles.

    Parameters
    ----------
    pose : array_like, shape (N, 3)
        Robot poses ``(x, y, theta)``.
    ref : array_like, shape (N, 5)
        References ``(x_d, y_d, theta_d, v_d, omega_d)`` (``v_d > 0``).
    kappa_min : float, optional
        ``|kappa| < kappa_min`` is a line.

    Returns
    -------
    dict
        ``z1`` (timing error, m), ``d`` (lateral, m, left positive), ``psi`` (rad),
        ``kappa`` (1/m, 0 on lines), ``m`` (``1 - kappa d``), ``centre`` (N, 2; NaN on
        lines), ``outward`` (N,) heading pointing away from the centre (rad), each (N,).

    Raises
    ------
    DimensionError
        Wrong shapes.
    ParameterError
        A reference speed ``v_d <= 0`` (the path frame needs a moving reference).
    """
    P = np.atleast_2d(np.asarray(pose, dtype=float))
    R = np.atleast_2d(np.asarray(ref, dtype=float))
    if P.shape[-1] != 3 or R.shape[-1] != 5 or P.shape[0] != R.shape[0]:
        raise DimensionError(f"pose must be (N, 3) and ref (N, 5), got {P.shape} and {R.shape}")
    vd, wd = R[:, 3], R[:, 4]
    if np.any(~(vd > 0)):
        raise ParameterError(f"reference speeds must be > 0 (the path frame needs a moving reference), got {vd}")
    kap = wd / vd
    line = np.abs(kap) < kappa_min
    kap = np.where(line, 0.0, kap)
    th_d = R[:, 2]
    c, s = np.cos(th_d), np.sin(th_d)
    dx, dy = P[:, 0] - R[:, 0], P[:, 1] - R[:, 1]
    z1 = c * dx + s * dy
    d = -s * dx + c * dy
    psi = wrap_angle(P[:, 2] - th_d)
    m = np.ones_like(z1)
    centre = np.full((P.shape[0], 2), np.nan)
    outward = np.full(P.shape[0], np.nan)
    circ = ~line
    if np.any(circ):
        k = kap[circ]
        cx, cy = R[circ, 0] - s[circ] / k, R[circ, 1] + c[circ] / k
        rx, ry = P[circ, 0] - cx, P[circ, 1] - cy
        r = np.hypot(rx, ry)
        phi = np.arctan2(ry, rx)
        phi_d = np.arctan2(R[circ, 1] - cy, R[circ, 0] - cx)
        z1[circ] = wrap_angle(phi - phi_d) / k
        d[circ] = 1.0 / k - np.sign(k) * r
        psi[circ] = wrap_angle(P[circ, 2] - (phi + np.sign(k) * np.pi / 2))
        m[circ] = np.abs(k) * r
        centre[circ] = np.column_stack([cx, cy])
        outward[circ] = phi
    return {"z1": z1, "d": d, "psi": psi, "kappa": kap, "m": m, "centre": centre, "outward": outward}


def _positive(name: str, value: float, *, zero: bool = False) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0 or (value == 0 and not zero):
        raise ParameterError(f"{name} must be finite and {'>=' if zero else '>'} 0, got {value!r}")
    return value


@dataclass(frozen=True)
class PathFrameLaw:
    """Bounded fixed-time tracking law in the path frame (see the module docstring).

    Parameters
    ----------
    v_max, omega_max : float
        Robot limits ``|v| <= v_max`` (m/s), ``|omega| <= omega_max`` (rad/s); Minilab 0.8 and 2.
    v_min : float
        Speed floor while tracking (m/s, ``> 0``): the slowest along-path speed, so
        ``Sigma_1`` slows down by at most ``v_d - v_min``.
    catch_up : float
        Largest along-path speed excess ``phi1`` over ``v_d`` (m/s).
    k1, k2 : float
        ``Sigma_1`` gains of ``-(k1 sig(z1)^(1/2) + k2 sig(z1)^(3/2))`` (``m^(1/2)/s``, ``m^(-1/2)/s``).
    lateral : BoundedSliding
        ``Sigma_2`` block in path-distance units (``alpha1`` in 1/m, ...); its ``slope`` is
        ``tan(psi_c)``, the steepest approach to the path.
    align_above : float
        ``|psi|`` beyond which tracking hands back to the *align* mode (rad, ``> atan(slope)``).
    turn_rate : float
        Largest turn rate of the *align* and *escape* modes (rad/s, ``<= omega_max``).
    align_gains : (float, float)
        ``(k1, k2)`` of the *align* mode's heading law ``psi' = -sat_turn_rate(k1 sig(e)^(1/2) +
        k2 sig(e)^(3/2))`` on the heading error ``e`` (its exact flow over a sample: the heading
        lands on its target in finite time, decelerating smoothly).
    accel_max : float or None
        Slew limit of the commanded speed while tracking, m/s^2 (``|v_k - v_{k-1}| <= accel_max h``
        before the turn-rate cap, which may still lower ``v`` faster, as the switch to the align and
        escape modes does; default none: the kinematic law).
    alpha_max : float or None
        Slew limit of the commanded turn rate, rad/s^2 (default none).  Like ``accel_max``, a choice
        for a physical robot (its wheels' acceleration); not covered by the proof.
    core : float
        ``m_core``: on a circle, ``m < core`` (the disc of radius ``core / |kappa|`` around
        the centre) is escaped first; tracking resumes at ``m >= core + core_margin``.
    core_margin : float
        Hysteresis of the escape (``> 0``).
    escape_speed : float
        Speed of the escape, m/s.
    terminal : bool
        Use the two-step exact landing of the lateral block near the origin.
    kappa_min : float
        Curvatures below it are lines.

    Raises
    ------
    ParameterError
        A non-positive or non-finite parameter, ``v_min >= v_max``, ``turn_rate > omega_max``,
        ``align_above`` not in ``(atan(slope), pi/2)``.
    """

    v_max: float = 0.8
    omega_max: float = 2.0
    v_min: float = 0.1
    catch_up: float = 0.5
    k1: float = 1.0
    k2: float = 0.5
    lateral: BoundedSliding = field(default_factory=lambda: BoundedSliding(3.0, 0.2, 2.0, 0.5, 1.0, 0.3, 0.1))
    align_above: float = math.radians(60.0)
    turn_rate: float = 1.5
    align_gains: tuple[float, float] = (4.0, 2.0)
    accel_max: float | None = None
    alpha_max: float | None = None
    core: float = 0.5
    core_margin: float = 0.1
    escape_speed: float = 0.3
    terminal: bool = True
    kappa_min: float = 1e-6

    def __post_init__(self) -> None:
        for name in ("v_max", "omega_max", "v_min", "catch_up", "k1", "turn_rate", "core", "core_margin",
                     "escape_speed", "kappa_min"):  # fmt: skip
            _positive(name, getattr(self, name))
        gains = tuple(float(g) for g in self.align_gains)
        if len(gains) != 2:
            raise ParameterError(f"align_gains must be a pair (k1, k2), got {self.align_gains!r}")
        _positive("align_gains[0]", gains[0])
        _positive("align_gains[1]", gains[1], zero=True)
        object.__setattr__(self, "align_gains", gains)
        if self.accel_max is not None:
            _positive("accel_max", self.accel_max)
        if self.alpha_max is not None:
            _positive("alpha_max", self.alpha_max)
        _positive("k2", self.k2, zero=True)
        if not isinstance(self.lateral, BoundedSliding):
            raise ParameterError(f"lateral must be a BoundedSliding, got {type(self.lateral).__name__}")
        if self.v_min >= self.v_max:
            raise ParameterError(f"v_min = {self.v_min} must be < v_max = {self.v_max}")
        if self.turn_rate > self.omega_max:
            raise ParameterError(f"turn_rate = {self.turn_rate} must be <= omega_max = {self.omega_max}")
        if not (self.psi_c < self.align_above < math.pi / 2):
            raise ParameterError(f"align_above = {self.align_above:.4g} rad must lie in (atan(slope) = "
                                 f"{self.psi_c:.4g}, pi/2)")  # fmt: skip
        if self.escape_speed > self.v_max:
            raise ParameterError(f"escape_speed = {self.escape_speed} must be <= v_max = {self.v_max}")

    # ------------------------------------------------------------------ derived
    @property
    def psi_c(self) -> float:
        """Steepest heading of the approach, ``atan(lateral.slope)`` (rad)."""
        return math.atan(self.lateral.slope)

    def describe(self) -> dict[str, Any]:
        """Parameters (JSON-able)."""
        return {"v_max": self.v_max, "omega_max": self.omega_max, "v_min": self.v_min, "catch_up": self.catch_up,
                "k1": self.k1, "k2": self.k2, "lateral": self.lateral.to_dict(), "align_above": self.align_above,
                "turn_rate": self.turn_rate, "align_gains": list(self.align_gains), "accel_max": self.accel_max,
                "alpha_max": self.alpha_max, "core": self.core, "core_margin": self.core_margin,
                "escape_speed": self.escape_speed, "terminal": self.terminal, "kappa_min": self.kappa_min,
                "psi_c": self.psi_c}  # fmt: skip

    @classmethod
    def from_dict(cls, spec: dict[str, Any]) -> PathFrameLaw:
        """Rebuild from :meth:`describe`."""
        lat = dict(spec["lateral"])
        lateral = BoundedSliding(lat["alpha1"], lat["beta1"], lat["alpha2"], lat["beta2"], lat["slope"],
                                 lat["reach_cap"], lat["margin"])  # fmt: skip
        keys = ("v_max", "omega_max", "v_min", "catch_up", "k1", "k2", "align_above", "turn_rate", "accel_max",
                "alpha_max", "core", "core_margin", "escape_speed", "terminal", "kappa_min")  # fmt: skip
        return cls(lateral=lateral, align_gains=tuple(spec["align_gains"]), **{k: spec[k] for k in keys})

    # ------------------------------------------------------------------ the law
    def timing_window(self, z1: np.ndarray, kappa: np.ndarray, v_ref: np.ndarray) -> np.ndarray:
        """Move timing errors on a circle into the window ``(a - L, a]``, ``L = 2 pi / |kappa|`` (lines unchanged).

        A robot more than ``a`` ahead is one lap less ``L - a`` behind; ``a = L r_down / (r_down + r_up)``
        balances the time to wait (``r_down = v_d - v_min``) and to catch up (``r_up``,
        :meth:`catch_up_rate`), so the worst timing error costs the same on both sides.
        """
        z1 = np.asarray(z1, dtype=float).copy()
        circ = np.asarray(kappa) != 0.0
        for i in np.flatnonzero(circ):
            L = 2.0 * math.pi / abs(float(kappa[i]))
            down = float(v_ref[i]) - self.v_min
            up = self.catch_up_rate(float(v_ref[i]), float(kappa[i]))
            a = L * down / (down + up) if down > 0 and up > 0 else L / 2.0
            z1[i] = (z1[i] - a) % L - L + a
        return z1

    def initial_modes(self, pose: object, ref: object) -> np.ndarray:
        """Modes at the first decision: *escape* inside a circle's core, else *align*."""
        fc = frenet_coordinates(pose, ref, self.kappa_min)
        return np.where((fc["kappa"] != 0.0) & (fc["m"] < self.core), ESCAPE, ALIGN)

    def command(
        self,
        h: float,
        pose: object,
        ref: object,
        modes: object = None,
        scheme: str = "consistent",
        v_prev: object = None,
        omega_prev: object = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Robot commands ``(v, omega)`` held over ``[t, t + h)``.

        Parameters
        ----------
        h : float
            Sample period (s, ``> 0``).
        pose : array_like, shape (N, 3)
            Robot poses at ``t``.
        ref : array_like, shape (N, 5)
            References ``(x_d, y_d, theta_d, v_d, omega_d)`` at ``t``.
        modes : array_like of int, shape (N,), optional
            Modes of the previous decision (:data:`MODES`); default :meth:`initial_modes`.
        scheme : {"consistent", "explicit"}
            ``"consistent"``: exact flow of ``Sigma_1`` and implicit bounded sliding step of
            ``Sigma_2`` over the sample; ``"explicit"``: both laws evaluated at ``t``.
        v_prev, omega_prev : array_like, shape (N,), optional
            Commands of the previous sample (for ``accel_max``, ``alpha_max``; default 0).

        Returns
        -------
        v, omega : numpy.ndarray, shape (N,)
            Commands (``0 <= v <= v_max``, ``|omega| <= omega_max``).
        modes : numpy.ndarray of int, shape (N,)
            Modes for the next decision.
        info : dict
            ``capped`` (the speed was reduced for ``omega_max``), ``terminal`` (exact two-step
            landing used), ``z1``, ``d``, ``psi``, ``m``: arrays (N,).
        """
        if scheme not in ("consistent", "explicit"):
            raise ParameterError(f"scheme must be 'consistent' or 'explicit', got {scheme!r}")
        h = _positive("h", h)
        P = np.atleast_2d(np.asarray(pose, dtype=float))
        Rf = np.atleast_2d(np.asarray(ref, dtype=float))
        fc = frenet_coordinates(P, Rf, self.kappa_min)
        n = P.shape[0]
        modes = self.initial_modes(P, Rf) if modes is None else np.array(modes, dtype=int).reshape(n)
        d, psi, kap, m = fc["d"], fc["psi"], fc["kappa"], fc["m"]
        vd = Rf[:, 3]
        z1 = self.timing_window(fc["z1"], kap, vd)
        v = np.zeros(n)
        w = np.zeros(n)
        capped = np.zeros(n, dtype=bool)
        term = np.zeros(n, dtype=bool)
        new = modes.copy()
        lat = self.lateral
        # safety hand-backs (never taken inside the assumptions)
        new[(new == TRACK) & (np.abs(psi) > self.align_above)] = ALIGN
        new[(new != ESCAPE) & (kap != 0.0) & (m < self.core)] = ESCAPE
        new[(new == ESCAPE) & (kap == 0.0)] = ALIGN  # a line has no centre to escape from (the reference straightened)
        # ----- escape: turn to the outward normal in place, then drive out
        esc = new == ESCAPE
        if np.any(esc):
            err = wrap_angle(fc["outward"][esc] - P[esc, 2])
            turning = np.abs(err) > 1e-9
            w[esc] = np.clip(err / h, -self.turn_rate, self.turn_rate)
            v[esc] = np.where(turning, 0.0, self.escape_speed)
            done = m[esc] >= self.core + self.core_margin
            idx = np.flatnonzero(esc)
            new[idx[done]] = ALIGN
            v[idx[done]] = 0.0
            w[idx[done]] = 0.0
        # ----- align: turn in place to the slope of the sliding curve at d
        ali = new == ALIGN
        if np.any(ali):
            target = np.arctan(lat.q_star(d[ali]))
            err = wrap_angle(psi[ali] - target)
            if scheme == "consistent":
                nxt = fixed_time_flow(err, h, *self.align_gains, self.turn_rate, self.turn_rate)
                w[ali] = (nxt - err) / h  # in place: the path tangent at the projection does not move
            else:
                law = self.align_gains[0] * np.sqrt(np.abs(err)) + self.align_gains[1] * np.abs(err) ** 1.5
                w[ali] = -np.sign(err) * np.minimum(np.minimum(law, np.abs(err) / h), self.turn_rate)
            v[ali] = 0.0
            idx = np.flatnonzero(ali)
            new[idx[np.abs(err + h * w[ali]) <= 1e-12]] = TRACK
        # ----- track
        trk = (modes == TRACK) & (new == TRACK)
        if np.any(trk):
            vp = np.zeros(n) if v_prev is None else np.asarray(v_prev, dtype=float).reshape(n)
            vt, wt, ct, tt = self._track(h, z1[trk], d[trk], psi[trk], kap[trk], m[trk], vd[trk], scheme, vp[trk])
            v[trk], w[trk], capped[trk], term[trk] = vt, wt, ct, tt
        if self.alpha_max is not None:
            wp = np.zeros(n) if omega_prev is None else np.asarray(omega_prev, dtype=float).reshape(n)
            w = np.clip(w, wp - self.alpha_max * h, wp + self.alpha_max * h)
        w = np.clip(w, -self.omega_max, self.omega_max)
        v = np.clip(v, 0.0, self.v_max)
        return v, w, new, {"capped": capped, "terminal": term, "z1": z1, "d": d, "psi": psi, "m": m}

    def _track(self, h: float, z1: np.ndarray, d: np.ndarray, psi: np.ndarray, kap: np.ndarray, m: np.ndarray,
               vd: np.ndarray, scheme: str, v_prev: np.ndarray) -> tuple[np.ndarray, ...]:  # fmt: skip
        lat = self.lateral
        down = np.maximum(vd - self.v_min, 1e-9)
        if scheme == "consistent":
            z1n = np.array([fixed_time_flow(z, h, self.k1, self.k2, dn, self.catch_up) for z, dn in zip(z1, down)])
            sdot = vd + (z1n - z1) / h
        else:
            law = -(self.k1 * np.sign(z1) * np.sqrt(np.abs(z1)) + self.k2 * np.sign(z1) * np.abs(z1) ** 1.5)
            sdot = vd + np.clip(law, -down, self.catch_up)
        c = np.cos(psi)
        q = np.tan(psi)
        v = np.clip(sdot * m / c, self.v_min, self.v_max)
        if self.accel_max is not None:
            v = np.clip(v, v_prev - self.accel_max * h, v_prev + self.accel_max * h)
        capped = np.zeros_like(v, dtype=bool)
        term = np.zeros_like(v, dtype=bool)
        for _ in range(3):
            ds = h * v * c
            if scheme == "consistent":
                w2 = lat.step(d, q, ds)
                if self.terminal:
                    wa, ok = lat.terminal(d, q, ds)
                    w2 = np.where(ok, wa, w2)
                    term = ok
            else:
                w2 = lat.law(d, q)
            coef = kap * c / m + c**3 * w2
            omega = v * coef
            over = np.abs(omega) > self.omega_max
            if not np.any(over):
                break
            capped |= over
            v = np.where(over, self.omega_max / np.abs(coef) * (1.0 - 1e-12), v)
        return v, v * coef, capped, term

    # ------------------------------------------------------------------ assumptions and bound
    def catch_up_rate(self, v_ref_max: float, kappa: float) -> float:
        """Smallest along-path catch-up speed a robot behind its reference is guaranteed (m/s).

        Lines: ``min(catch_up, v_max cos(psi_c) - max v_d)`` (the speed cap can bind while the
        robot approaches the path at up to ``psi_c``); circles also ``v_max - max v_d`` and
        ``omega_max / |kappa| - max v_d`` (the turn-rate cap on the circle).
        """
        rate = min(self.catch_up, self.v_max * math.cos(self.psi_c) - v_ref_max)
        if kappa != 0.0:
            rate = min(rate, self.v_max - v_ref_max, self.omega_max / abs(kappa) - v_ref_max)
        return rate

    def assumptions(self, v_ref: tuple[float, float], kappa: float) -> list[str]:
        """Check the reference class of the settling bound; return the violated conditions (empty: all hold).

        Parameters
        ----------
        v_ref : (float, float)
            ``(min, max)`` of the reference speed ``v_d`` (m/s).
        kappa : float
            The (constant) curvature of the reference path (1/m; 0 for a line).

        Returns
        -------
        list of str
            One message per violated inequality, naming it and the shortfall.
        """
        lo, hi = float(v_ref[0]), float(v_ref[1])
        k = abs(float(kappa))
        M = self.lateral.input_bound
        out = []
        checks = [
            ("(B1) v_min < min v_d", self.v_min, lo, True),
            ("(B2) max v_d < v_max cos(psi_c)", hi, self.v_max * math.cos(self.psi_c), True),
            ("(B3) |kappa| max v_d < omega_max", k * hi, self.omega_max, True),
            ("(B4) v_max M <= omega_max", self.v_max * M, self.omega_max, False),
            ("(B5) v_min (|kappa| / core + M) <= omega_max", self.v_min * (k / self.core + M), self.omega_max, False),
        ]
        for name, left, right, strict in checks:
            if (left >= right) if strict else (left > right * (1 + 1e-12)):
                out.append(f"{name}: {left:.4g} vs {right:.4g} (short by {left - right:.4g})")
        if not out and self.catch_up_rate(hi, k) <= 0:
            out.append(f"catch-up rate {self.catch_up_rate(hi, k):.4g} m/s is not positive")
        return out

    def settling_bound(self, pose: object, ref: object, v_ref: tuple[float, float], h: float = 0.0) -> np.ndarray:
        """Semi-global settling bound of the closed loop from each pose (``docs/fixedtime_unicycle.md``, section 7).

        ``T = T_escape + T_align + T_track`` for a reference of constant curvature
        ``kappa`` and speed in ``v_ref``:

        * ``T_escape = pi / turn_rate + (core + core_margin - m0) / (|kappa| escape_speed)``
          when the robot starts in the core of a circle, else 0;
        * ``T_align``: settling time of the heading law from ``|wrap(psi - atan(q_star(d)))|`` (``pi``
          after an escape);
        * lines: ``T_track = max(T_1(z1), min(S(d) / v_min, (S(d) + z1^+) / min v_d))``, ``S`` the
          sliding distance of the lateral block, ``T_1`` the settling time of the saturated
          ``Sigma_1`` flow with the rates ``min v_d - v_min`` (ahead) and :meth:`catch_up_rate` (behind);
        * circles: ``T_track = S(d) / sigma_min + max(T_1(a), T_1(a - L))`` (in sequence; the timing
          window of :meth:`timing_window`), ``sigma_min = cos(psi_c) min(v_min, omega_max / (|kappa| /
          m_low + M))``, ``m_low = min(m, 1)``.

        ``z1`` is taken after the reference moved on during the escape and the alignment.
        With ``h > 0`` (a sampled run) one sample is added per mode switch (``3 h``); with
        ``accel_max``, ``v_max / accel_max`` (checked numerically, not proved).

        Parameters
        ----------
        pose : array_like, shape (N, 3)
            Initial robot poses.
        ref : array_like, shape (N, 5)
            Reference states at the start.
        v_ref : (float, float)
            Range of the reference speed over the run.
        h : float, optional
            Sample period of a sampled run (``0``: continuous time).

        Returns
        -------
        numpy.ndarray, shape (N,)
            Seconds (``inf`` where an assumption of :meth:`assumptions` fails).
        """
        fc = frenet_coordinates(pose, ref, self.kappa_min)
        lo, hi = float(v_ref[0]), float(v_ref[1])
        lat = self.lateral
        M = lat.input_bound
        out = np.full(fc["z1"].shape, math.inf)
        for k in np.unique(fc["kappa"]):
            rows = fc["kappa"] == k
            if self.assumptions((lo, hi), float(k)):
                continue
            z1, d, psi, m = (fc[key][rows].copy() for key in ("z1", "d", "psi", "m"))
            core = (k != 0.0) & (m < self.core)
            t_esc = np.where(core, math.pi / self.turn_rate + (self.core + self.core_margin - m) /
                             (max(abs(k), 1e-300) * self.escape_speed), 0.0)  # fmt: skip
            if k != 0.0:
                m = np.where(core, self.core + self.core_margin, m)
                d = np.where(core, (1.0 - m) / k, d)
            e_align = np.where(core, math.pi, np.abs(wrap_angle(np.arctan(lat.q_star(d)) - psi)))
            t_align = fixed_time_settling(e_align, *self.align_gains, self.turn_rate, self.turn_rate)
            z1 = z1 - np.where(z1 > 0, lo, hi) * (t_esc + t_align)
            S = lat.sliding_time(d)
            rates = (lo - self.v_min, self.catch_up_rate(hi, float(k)))
            if k == 0.0:
                t1 = fixed_time_settling(z1, self.k1, self.k2, *rates)
                t_track = np.maximum(t1, np.minimum(S / self.v_min, (S + np.maximum(z1, 0.0)) / lo))
            else:
                sigma_min = math.cos(self.psi_c) * np.minimum(self.v_min, self.omega_max /
                                                              (abs(k) / np.minimum(m, 1.0) + M))  # fmt: skip
                L = 2.0 * math.pi / abs(k)
                a = L * rates[0] / (rates[0] + rates[1])
                t1 = float(np.max(fixed_time_settling(np.array([a, a - L]), self.k1, self.k2, *rates)))
                t_track = S / sigma_min + t1
            slew = 0.0 if self.accel_max is None else self.v_max / self.accel_max
            slew += 0.0 if self.alpha_max is None else 2.0 * self.omega_max / self.alpha_max
            out[rows] = t_esc + t_align + t_track + slew + 3.0 * float(h)
        return out
