r"""Bounded fixed-time tracking and consensus of unicycles under the robot's limits (Minilab: 0.8 m/s, 2 rad/s).

The thesis's unicycle laws (:mod:`dmpc.fixedtime.unicycle`, Theorems 5-7) are
global but unbounded (their sign gains command thousands of m/s in transients)
and lose controllability on straight references (Assumption 5).  The laws here
keep their two-subsystem sliding-mode structure but build the chained form on
the reference's path (:mod:`dmpc.fixedtime.pathframe`), bound every term, and
discretise the homogeneous terms consistently (:mod:`dmpc.fixedtime.consistent`,
:mod:`dmpc.fixedtime.bounded_sliding`):

* :class:`BoundedUnicycleTracking` -- robots track a reference ``(x_d, y_d,
  theta_d, v_d, omega_d)`` they know at every sample (thesis Algorithm 5);
* :class:`BoundedUnicycleProtocol` -- followers estimate a leader with the
  distributed fixed-time observer of (2.66), written for the leader's pose and
  speeds (gains (2.68), three cascaded stages: ``T_o = 3 pi / eps``), and each
  tracks the estimate shifted by its world-frame formation offset; they hold
  still until ``T_o`` (as (2.83)-(2.85) do).

The state of a robot is ``(x, y, theta, v, omega)``: its pose and the speeds it
was last commanded (held over the sample); the input is the command ``(v, omega)``.
The settling bound with the limits in it, its assumptions and its proof are in
``docs/fixedtime_unicycle.md`` (section 7): it is semi-global (it grows with the
initial error, as it must under bounded speeds) and is fixed-time once the error is
inside the region where no limit binds.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import DimensionError, GainConditionWarning, ParameterError
from ..plants.kinematics import exact_step
from ..validation import positive_float
from .chained import pose_to_chained
from .chained_observer import implicit_correction
from .chained_system import _check_pair, _gain_issue
from .network import LeaderFollowerNetwork
from .pathframe import PathFrameLaw, frenet_coordinates
from .result import FixedTimeResult
from .simulation import FixedTimeSystem
from .simulation import simulate as _engine_simulate

__all__ = [
    "STATE_NAMES",
    "UNITS",
    "BoundedUnicycleProtocol",
    "BoundedUnicycleTracking",
    "as_chained",
    "twist_leader_rhs",
    "twist_plant_step",
]

#: State of a robot (and of the leader): pose and the held speeds.
STATE_NAMES = ["x", "y", "theta", "v", "omega"]
#: Units of the state and of the input (the command ``(v, omega)``).
UNITS = {"x": ["m", "m", "rad", "m/s", "rad/s"], "y": ["m", "m", "rad", "m/s", "rad/s"], "u": ["m/s", "rad/s"]}
#: Mode code of a robot that has not decided yet (before ``T_o``).
NOT_STARTED = -1


def twist_leader_rhs(x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
    """Leader (reference) dynamics: ``(v cos theta, v sin theta, omega, a, alpha)``, ``u0 = (a, alpha)`` (2,)."""
    return np.array([x0[3] * math.cos(x0[2]), x0[3] * math.sin(x0[2]), x0[4], u0[0], u0[1]])


def twist_plant_step(h: float, x: np.ndarray, u: np.ndarray, d: np.ndarray, limits: tuple[float, float] | None
                     ) -> np.ndarray:  # fmt: skip
    """Robots over ``h`` seconds: the command ``u`` (rows, 2) clipped to ``limits``, plus ``d``, on exact arcs.

    Parameters
    ----------
    h : float
        Step, seconds.
    x : numpy.ndarray, shape (rows, 5)
        States ``(x, y, theta, v, omega)``.
    u, d : numpy.ndarray, shape (rows, 2)
        Commanded speeds and a disturbance added to the applied speeds (slip).
    limits : (float, float) or None
        The robot's own saturation ``(v_max, omega_max)`` (none: unsaturated).

    Returns
    -------
    numpy.ndarray, shape (rows, 5)
        New states; their speeds are the commands after the saturation (what the robot was told).
    """
    cmd = np.asarray(u, dtype=float)
    if limits is not None:
        cmd = np.column_stack([np.clip(cmd[:, 0], -limits[0], limits[0]), np.clip(cmd[:, 1], -limits[1], limits[1])])
    pose = exact_step(x[:, :3], cmd + d, h)
    return np.column_stack([pose, cmd])


def _validate_states(name: str, value: object, rows: int | None = None) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] not in (3, 5) or (rows is not None and arr.shape[0] != rows):
        want = f"({rows}, 3) or ({rows}, 5)" if rows is not None else "(3,), (5,), (N, 3) or (N, 5)"
        raise DimensionError(f"{name} must have shape {want} (poses, or poses and speeds), got {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite")
    if arr.shape[1] == 3:
        arr = np.column_stack([arr, np.zeros((arr.shape[0], 2))])
    return arr


def _leader_state(value: object) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (5,):
        raise DimensionError(f"leader_x0 must have shape (5,): (x, y, theta, v, omega), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError("leader_x0 must be finite")
    if not arr[3] > 0:
        raise ParameterError(f"the reference speed leader_x0[3] must be > 0 (the path frame needs a moving "
                             f"reference), got {arr[3]!r}")  # fmt: skip
    return arr


class _BoundedBase:
    """What both bounded protocols share: state layout, dynamics, the decision, the bound and the result."""

    n = 5
    m = 2
    name = "bounded-unicycle"

    law: PathFrameLaw
    plant_limits: tuple[float, float] | None
    observer_time: float = 0.0

    def _init_law(self, law: PathFrameLaw | None, saturate: bool, law_params: dict[str, Any]) -> None:
        if law is not None and law_params:
            raise ParameterError(f"give either law or its parameters {sorted(law_params)}, not both")
        if law is not None and not isinstance(law, PathFrameLaw):
            raise ParameterError(f"law must be a PathFrameLaw, got {type(law).__name__}")
        self.law = law if law is not None else PathFrameLaw(**law_params)
        self.plant_limits = (self.law.v_max, self.law.omega_max) if saturate else None

    # ------------------------------------------------------------------ local interface (engine and agents)
    def leader_rhs(self, t: float, x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
        """Leader / reference dynamics, :func:`twist_leader_rhs`."""
        return twist_leader_rhs(x0, u0)

    def plant_step(self, t: float, h: float, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Robots over ``h`` with ``u``, ``d`` (rows, 2) held, :func:`twist_plant_step` with :attr:`plant_limits`."""
        return twist_plant_step(h, x, u, d, self.plant_limits)

    def decide(self, t: float, h: float, x: np.ndarray, ref: np.ndarray, modes: np.ndarray | None,
               scheme: str = "implicit") -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:  # fmt: skip
        """Commands of the robots of the rows of ``x`` over ``[t, t + h)``.

        Parameters
        ----------
        t, h : float
            Time of the decision and sample period, seconds.
        x : numpy.ndarray, shape (rows, 5)
            Robot states.
        ref : numpy.ndarray, shape (rows, 5)
            Each robot's reference ``(x_d, y_d, theta_d, v_d, omega_d)`` at ``t``.
        modes : numpy.ndarray of int, shape (rows,), or None
            Modes of the previous decision (``-1`` or ``None``: first decision).
        scheme : {"implicit", "explicit"}
            ``"implicit"``: the consistent discretisation; ``"explicit"``: the law at the sample.

        Returns
        -------
        u : numpy.ndarray, shape (rows, 2)
            ``(v, omega)``.
        modes : numpy.ndarray of int, shape (rows,)
        info : dict of numpy.ndarray
            ``capped``, ``terminal`` (see :meth:`PathFrameLaw.command`).
        """
        rows = x.shape[0]
        if t < self.observer_time - 1e-12:
            hold = np.full(rows, NOT_STARTED) if modes is None else np.asarray(modes, dtype=int)
            return np.zeros((rows, 2)), hold, {"capped": np.zeros(rows, bool), "terminal": np.zeros(rows, bool)}
        prev = None if modes is None or np.all(np.asarray(modes) == NOT_STARTED) else np.asarray(modes, dtype=int)
        if prev is not None and np.any(prev == NOT_STARTED):
            first = self.law.initial_modes(x[:, :3], ref)
            prev = np.where(prev == NOT_STARTED, first, prev)
        v, w, new, info = self.law.command(
            h,
            x[:, :3],
            ref,
            prev,
            "consistent" if scheme == "implicit" else "explicit",
            v_prev=x[:, 3],
            omega_prev=x[:, 4],
        )
        return np.column_stack([v, w]), new, info

    # ------------------------------------------------------------------ bound
    def reference_class(self, leader: np.ndarray) -> dict[str, Any]:
        """Speed range and curvature of a reference trajectory (K, 5); whether its curvature is constant."""
        v = leader[:, 3]
        kappa = np.where(np.abs(v) > 0, leader[:, 4] / np.where(v == 0, 1.0, v), np.inf)
        k0 = float(kappa[0]) if abs(kappa[0]) >= self.law.kappa_min else 0.0
        constant = bool(np.all(np.abs(kappa - k0) <= 1e-6 * (1.0 + abs(k0))))
        return {"v_ref": (float(np.min(v)), float(np.max(v))), "kappa": k0, "constant_curvature": constant}

    def bound_for(self, x0: np.ndarray, ref0: np.ndarray, v_ref: tuple[float, float], h: float = 0.0) -> np.ndarray:
        """Settling bound (s) of each robot from its state ``x0`` (N, 5) and reference ``ref0`` (N, 5) at ``T_o``."""
        return self.law.settling_bound(x0[:, :3], ref0, v_ref, h) + self.observer_time

    def describe_law(self) -> dict[str, Any]:
        """Law and plant parameters (for ``describe``)."""
        return {"law": self.law.describe(), "plant_limits": None if self.plant_limits is None else
                list(self.plant_limits), "observer_time": self.observer_time}  # fmt: skip

    # ------------------------------------------------------------------ result
    def _finish(self, res: FixedTimeResult, refs0: np.ndarray, x0: np.ndarray, sample_period: float | None
                ) -> FixedTimeResult:  # fmt: skip
        """Extras (poses, speeds, chained views), the reference class, the assumptions and the bound."""
        x, lead = res.x, res.x_leader
        K = res.t.size
        res.extras.update(
            pose=x[..., :3].copy(), leader_pose=lead[:, :3].copy(), v_cmd=res.u[..., 0].copy(),
            v=x[1:, :, 3].copy(), omega=x[..., 4].copy(), omega_cmd=res.u[..., 1].copy(),
        )  # fmt: skip
        cls = self.reference_class(lead)
        msgs = self.law.assumptions(cls["v_ref"], cls["kappa"])
        if not cls["constant_curvature"]:
            msgs.append("the reference's curvature changes along the run: the bound is that of its initial "
                        "curvature and holds while the reference keeps it")  # fmt: skip
        h = 0.0 if sample_period is None else float(sample_period)
        bounds = self.bound_for(x0, refs0, cls["v_ref"], h)
        res.meta.update(
            state_names=list(STATE_NAMES), units=UNITS, x_coordinates="pose and held speeds (x, y, theta, v, omega)",
            reference_class={**cls, "v_ref": list(cls["v_ref"])}, assumption_messages=msgs,
            settling_bound=float(np.max(bounds)), settling_bound_per_agent=bounds.tolist(),
            peak_abs_v=float(np.nanmax(np.abs(res.u[..., 0]))) if K > 1 else 0.0,
            peak_abs_omega=float(np.nanmax(np.abs(res.u[..., 1]))) if K > 1 else 0.0,
        )  # fmt: skip
        for msg in msgs:
            warnings.warn(msg, GainConditionWarning, stacklevel=3)
        return res


def as_chained(res: FixedTimeResult) -> FixedTimeResult:
    """Return the same run in the thesis's chained coordinates ``(theta, omega, q2, q3)`` (chapter 5 figures).

    ``x``, ``x_leader``, ``x_hat`` become chained states of the poses and turn rates;
    ``u`` the chained inputs the commands correspond to, ``u1 = (omega_{k+1} - omega_k) / T``
    and ``u2 = v - q2 omega``.  The pose-and-speed record stays in ``extras["state"]``,
    ``extras["leader_state"]``.

    Parameters
    ----------
    res : FixedTimeResult
        A result of :class:`BoundedUnicycleTracking` or :class:`BoundedUnicycleProtocol`.

    Returns
    -------
    FixedTimeResult
    """
    x, lead = res.x, res.x_leader
    z = pose_to_chained(x[..., :3], x[..., 4])
    zl = pose_to_chained(lead[:, :3], lead[:, 4])
    zh = pose_to_chained(res.x_hat[..., :3], res.x_hat[..., 4]) if "estimate" in res.extras else z
    T = float(res.T) if res.T else 1.0
    u1 = (res.u[..., 1] - x[:-1, :, 4]) / T
    u2 = res.u[..., 0] - z[:-1, :, 2] * res.u[..., 1]
    extras = {k: v for k, v in res.extras.items() if k not in ("estimate", "reference_offset")}
    extras.update(state=x.copy(), leader_state=lead.copy(), estimate=zh)
    out = FixedTimeResult(
        t=res.t, y=z, u=np.stack([u1, u2], axis=-1), du=res.du, status=res.status, solve_time=res.solve_time,
        iterations=res.iterations, fallback=res.fallback, graph_index=res.graph_index, T=res.T, x=z, leader=zl,
        meta={**res.meta, "state_names": ["theta", "omega", "q2", "q3"],
              "x_coordinates": "chained (theta, omega, q2, q3) of the poses; pose and speeds in extras['state']"},
        extras=extras, kind="fixed-time",
    )  # fmt: skip
    return out


def _fixed_steps(kwargs: dict[str, Any], sample_period: float | None) -> None:
    """Continuous mode: steps of ``dt`` throughout (the laws are bounded, nothing is stiff).

    The engine's magnitude-aware step control would halve the step at every jump of the
    commands (a mode switch), which the held speeds in the state show as an ``O(1)`` change.
    """
    if sample_period is None:
        kwargs.setdefault("max_rel_change", 1e12)


# ----------------------------------------------------------------------------- engine adapter
class _Adapter(FixedTimeSystem):
    """Per-run bridge between a bounded protocol and the fixed-time engine (modes held across steps)."""

    n = 5
    m = 2

    def __init__(self, proto: _BoundedBase, N: int, leader_input: Callable, dt: float):
        self.p = proto
        self.N = N
        self.leader_input = leader_input
        self.observer_time = proto.observer_time
        self.exchange_rounds = getattr(proto, "exchange_rounds", 1)
        self.name = proto.name
        self.dt = dt
        self.modes: np.ndarray | None = None
        self._pending: tuple[float, np.ndarray] | None = None
        self.xh_now: np.ndarray | None = None
        self._last_u: np.ndarray | None = None
        self.capped = 0

    def describe(self) -> dict[str, Any]:
        return self.p.describe()

    def leader_rhs(self, t: float, x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
        return twist_leader_rhs(x0, u0)

    def plant_rhs(self, t: float, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        lim = self.p.plant_limits
        cmd = (
            u
            if lim is None
            else np.column_stack([np.clip(u[:, 0], -lim[0], lim[0]), np.clip(u[:, 1], -lim[1], lim[1])])
        )
        v, w = cmd[:, 0] + d[:, 0], cmd[:, 1] + d[:, 1]
        zero = np.zeros(x.shape[0])
        return np.column_stack([v * np.cos(x[:, 2]), v * np.sin(x[:, 2]), w, zero, zero])

    def plant_step(self, t: float, h: float, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return self.p.plant_step(t, h, x, u, d)

    def sampled_controller(self, T: float, scheme: str, xhat0: np.ndarray | None = None) -> Any:
        return self.p.sampled_agent(T, scheme, self.leader_input, xhat0)

    def _references(self, xh: np.ndarray) -> np.ndarray:
        return self.p.references(xh)

    def _decide(self, t: float, h: float, x: np.ndarray, xh: np.ndarray, scheme: str) -> np.ndarray:
        if self._pending is not None and t > self._pending[0] + 1e-15:
            self.modes = self._pending[1]  # the previous step was accepted
        if h < 0.5 * self.dt and self._last_u is not None:
            # a sliver step that only reaches a record time: hold the input (the law over a vanishing step
            # would resolve round-off errors as if they were real: the sliding curve is not Lipschitz at 0)
            return self._last_u
        u, new, info = self.p.decide(t, h, x, self._references(xh), self.modes, scheme)
        self._pending = (t, new)
        self._last_u = u
        self.capped += int(np.any(info["capped"]))
        return u

    def control(self, t: float, x: np.ndarray, xhat: np.ndarray, rows: Any = None) -> np.ndarray:
        return self._decide(t, self.dt, x, xhat, "explicit")

    def control_implicit(self, t: float, h: float, x: np.ndarray, xhat_next: np.ndarray, d: np.ndarray,
                         rows: Any = None) -> np.ndarray:  # fmt: skip
        xh = self.xh_now if self.xh_now is not None else xhat_next
        return self._decide(t, h, x, xh, "implicit")


class _TrackingAdapter(_Adapter):
    def observer_rhs(self, t: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        u0 = np.asarray(self.leader_input(t), dtype=float)
        return np.array([twist_leader_rhs(row, u0) for row in xhat])

    def observer_predict(self, t: float, h: float, xhat: np.ndarray) -> np.ndarray:
        self.xh_now = xhat
        return xhat

    def observer_correct(self, t: float, h: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return np.broadcast_to(x0, (self.N, 5)).copy()  # the reference is known exactly

    def default_xhat0(self, x0: np.ndarray, leader_x0: np.ndarray) -> np.ndarray:
        return np.broadcast_to(leader_x0, (self.N, 5)).copy()

    def communication(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros((self.N, self.N)), np.ones(self.N)


class _ConsensusAdapter(_Adapter):
    def __init__(self, proto: BoundedUnicycleProtocol, leader_input: Callable, dt: float):
        super().__init__(proto, proto.net.N, leader_input, dt)
        self.net = proto.net
        self._hinv = np.linalg.inv(proto.net.H)

    def observer_rhs(self, t: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return self.p.observer_rate(xhat, self.net.disagreement(xhat, x0))

    def observer_predict(self, t: float, h: float, xhat: np.ndarray) -> np.ndarray:
        self.xh_now = xhat
        return self.p.observer_predict(t, h, xhat)

    def observer_correct(self, t: float, h: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return implicit_correction(self.net.H, self._hinv, xhat, x0, h, self.p.rho, self.p.sigma)


# ----------------------------------------------------------------------------- the protocols
class BoundedUnicycleTracking(_BoundedBase):
    r"""Bounded fixed-time tracking of a known reference by one or several independent robots.

    Each robot runs :class:`~dmpc.fixedtime.pathframe.PathFrameLaw` on its reference
    ``(x_d, y_d, theta_d, v_d, omega_d)`` (the leader's state, known at every sample:
    thesis Algorithm 5).  Commands respect ``|v| <= v_max``, ``|omega| <= omega_max`` by
    construction; with ``saturate=True`` the plant also clips them (it never has to).

    Parameters
    ----------
    law : PathFrameLaw, optional
        The law (default: the Minilab's, ``PathFrameLaw()``); or give its parameters as keywords.
    saturate : bool, optional
        The plant clips the commands to the law's limits (default ``True``).
    **law_params
        Parameters of :class:`~dmpc.fixedtime.pathframe.PathFrameLaw` (``v_max``, ``omega_max``, ...).

    Attributes
    ----------
    observer_time : float
        0 (the reference is known).
    exchange_rounds : int
        1 (the robots exchange nothing).

    Raises
    ------
    ParameterError
        Both ``law`` and parameters, or invalid parameters.
    """

    name = "bounded-unicycle-tracking"
    exchange_rounds = 1

    def __init__(self, law: PathFrameLaw | None = None, *, saturate: bool = True, **law_params: Any) -> None:
        self._init_law(law, bool(saturate), law_params)
        self.observer_time = 0.0

    def references(self, xh: np.ndarray) -> np.ndarray:
        """Return the robots' references: the reference state itself (rows, 5)."""
        return np.asarray(xh, dtype=float)

    def describe(self) -> dict[str, Any]:
        """Parameters for the result metadata (and :func:`dmpc.fixedtime.agents.protocol_from_spec`)."""
        return {"protocol": self.name, **self.describe_law(), "saturate": self.plant_limits is not None}

    def sampled_agent(self, T: float, scheme: str, leader_input: Callable | None = None, xhat0: Any = None) -> Any:
        """Return the sampled-data agent (:class:`~dmpc.fixedtime.agents.BoundedTrackingAgent`)."""
        from .agents import BoundedTrackingAgent

        return BoundedTrackingAgent(self, T, scheme)

    def settling_bound_for(self, x0: object, leader_x0: object, v_ref: tuple[float, float] | None = None,
                           sample_period: float | None = None) -> np.ndarray:  # fmt: skip
        """Return the a priori bound (s) for robots starting at ``x0`` (N, 3 or 5), reference ``leader_x0`` (5,).

        ``v_ref`` is the range of the reference speed over the run (default: its initial speed);
        the reference is assumed to keep its initial curvature.
        """
        x = _validate_states("x0", x0)
        ref = np.broadcast_to(_leader_state(leader_x0), (x.shape[0], 5))
        v_ref = (ref[0, 3], ref[0, 3]) if v_ref is None else v_ref
        return self.bound_for(x, ref, v_ref, 0.0 if sample_period is None else float(sample_period))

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
        """Simulate robots tracking the reference generated by ``leader_x0`` and ``leader_input``.

        Parameters
        ----------
        x0 : array_like, shape (3,), (5,), (N, 3) or (N, 5)
            Initial poses (speeds 0) or states of ``N`` independent robots.
        leader_x0 : array_like, shape (5,)
            Reference at ``t = 0``: ``(x, y, theta, v, omega)`` with ``v > 0``.
        t_final : float
            Horizon, seconds.
        leader_input : callable, optional
            ``t -> (a, alpha)``: the reference's accelerations (default zero: a line or a circle).
        disturbance : callable, optional
            ``d(t, x) -> (N, 2)``: added to the applied speeds (the robots do not know it).
        xhat0 : ignored
            Present for the common signature.
        dt, sample_period, scheme : optional
            As :func:`dmpc.fixedtime.simulation.simulate`; ``sample_period=0.1`` is the Minilab's
            10 Hz, ``scheme="implicit"`` the consistent discretisation, ``"explicit"`` the law
            evaluated at the samples.
        **kwargs
            Passed to the engine (``record_dt``, ``max_rel_change``, ``meta``, ...).

        Returns
        -------
        FixedTimeResult
            ``x`` (K, N, 5), ``x_leader`` (K, 5), ``u`` (K-1, N, 2) the commands; ``extras``
            ``pose``, ``leader_pose``, ``v_cmd``, ``v`` (applied), ``omega``, ``omega_cmd``;
            ``meta["settling_bound"]`` (largest over the robots), ``settling_bound_per_agent``,
            ``reference_class``, ``assumption_messages`` (also warned), ``peak_abs_v``, ``peak_abs_omega``.
        """
        x = _validate_states("x0", x0)
        lx = _leader_state(leader_x0)
        ui = leader_input if leader_input is not None else (lambda t: np.zeros(2))
        _fixed_steps(kwargs, sample_period)
        adapter = _TrackingAdapter(self, x.shape[0], ui, 1e-3 if dt is None else float(dt))
        res = _engine_simulate(adapter, x, lx, t_final, ui, disturbance, np.broadcast_to(lx, x.shape), dt,
                               sample_period, scheme, **kwargs)  # fmt: skip
        res.meta["capped_steps"] = adapter.capped
        # no observer: each robot knows its reference at every sample (the engine's record of the broadcast
        # runs one sample ahead, which would read as an estimation error of v_d h)
        res.extras["estimate"] = np.broadcast_to(res.x_leader[:, None, :], res.x.shape).copy()
        return self._finish(res, np.broadcast_to(lx, x.shape), x, sample_period)


class BoundedUnicycleProtocol(_BoundedBase):
    r"""Observer-based bounded fixed-time leader-follower consensus of unicycles (world-frame formation).

    Observer: (2.66) for the leader state ``(x, y, theta, v, omega)`` with drifts
    ``(hat v cos hat theta, hat v sin hat theta, hat omega, 0, 0)`` and gains (2.68):
    ``sigma_k = eps sqrt(N) / (2 lambda_min)^(3/2)``, ``rho_k = eps sqrt(lambda_max / (2 lambda_min))``
    plus the leader's acceleration bounds on the speed components.  The speeds converge
    first, then the heading, then the position (the cascade of Theorem 6, one more
    stage): ``T_o = 3 pi / eps``.  Until ``T_o`` the followers hold still; then follower
    ``i`` tracks ``(hat x + delta_i, hat y + delta_i, hat theta, hat v, hat omega)`` (its
    formation offset ``delta_i``, world frame: a translated unicycle path has the same
    speeds) with :class:`~dmpc.fixedtime.pathframe.PathFrameLaw`.

    Parameters
    ----------
    net : LeaderFollowerNetwork
        Undirected connected follower graph and pinning (Assumption 6).
    law : PathFrameLaw, optional
        Tracking law (default ``PathFrameLaw()``); or its parameters as keywords.
    eps : float, optional
        Observer parameter (gains (2.68)); or give ``rho`` and ``sigma``.
    u0_max : (float, float)
        Bounds of the leader's accelerations ``(|a|, |alpha|)`` (m/s^2, rad/s^2).
    offsets : array_like, shape (N, 2), optional
        World-frame formation offsets (m), default zero.
    rho, sigma : float or (5,) array_like, optional
        Explicit observer gains (the certified ``eps`` is computed from them).
    saturate : bool, optional
        The plant clips the commands to the law's limits.
    strict : bool, optional
        Raise instead of warning when the observer gains do not certify the requested ``eps``.
    **law_params
        Parameters of :class:`~dmpc.fixedtime.pathframe.PathFrameLaw`.

    Attributes
    ----------
    rho, sigma : numpy.ndarray, shape (5,)
    eps : float
        Certified: each stage satisfies ``V' <= -eps V^(1/2) - eps V^(3/2)``.
    observer_time : float
        ``T_o = 3 pi / eps``.
    exchange_rounds : int
        Exchange rounds per sample of the sampled observer (30, as :class:`~dmpc.fixedtime.UnicycleProtocol`).
    """

    name = "bounded-unicycle-consensus"
    exchange_rounds = 30

    def __init__(
        self,
        net: LeaderFollowerNetwork,
        law: PathFrameLaw | None = None,
        *,
        eps: float | None = None,
        u0_max: object = (0.0, 0.0),
        offsets: object = None,
        rho: object | None = None,
        sigma: object | None = None,
        saturate: bool = True,
        strict: bool = False,
        **law_params: Any,
    ) -> None:
        if not isinstance(net, LeaderFollowerNetwork):
            raise TypeError(f"net must be a LeaderFollowerNetwork, got {type(net).__name__}")
        self.net = net
        self._init_law(law, bool(saturate), law_params)
        self.u0_max = _check_pair("u0_max", u0_max)
        self.strict = bool(strict)
        N = net.N
        off = np.zeros((N, 2)) if offsets is None else np.asarray(offsets, dtype=float)
        if off.shape != (N, 2):
            raise DimensionError(f"offsets must have shape ({N}, 2), got shape {off.shape}")
        if not np.all(np.isfinite(off)):
            raise ParameterError("offsets must be finite")
        self.offsets = off
        lmin, lmax = net.lambda_min, net.lambda_max
        kappa = math.sqrt(lmax / (2 * lmin))
        lead = np.array([0.0, 0.0, 0.0, self.u0_max[0], self.u0_max[1]])
        if eps is not None:
            if rho is not None or sigma is not None:
                raise ParameterError("give either eps or (rho, sigma), not both")
            self.eps_design: float | None = positive_float("eps", eps)
            self.rho = lead + self.eps_design * kappa
            self.sigma = np.full(5, self.eps_design * math.sqrt(N) / (2 * lmin) ** 1.5)
        else:
            if rho is None or sigma is None:
                raise ParameterError("give eps (gains (2.68)) or both rho and sigma")
            self.eps_design = None
            self.rho = self._vector("rho", rho)
            self.sigma = self._vector("sigma", sigma)
        net_rho = self.rho - lead
        self.eps = min(math.sqrt(2 * lmin) * float(net_rho.min()), float(self.sigma.min()) * (2 * lmin) ** 1.5 /
                       math.sqrt(N))  # fmt: skip
        if self.eps <= 0:
            k = int(np.argmin(net_rho))
            raise ParameterError(f"observer: rho[{k}] = {self.rho[k]:.4g} must exceed the leader's acceleration bound "
                                 f"{lead[k]:.4g}")  # fmt: skip
        if self.eps_design is not None and self.eps < self.eps_design * (1 - 1e-12):
            _gain_issue(f"observer gains (2.68) certify only eps = {self.eps:.4g} < eps = {self.eps_design:.4g} "
                        f"(lambda_max(L+B) = {lmax:.4g} < 1)", self.strict)  # fmt: skip
        self.observer_time = 3.0 * math.pi / self.eps

    @staticmethod
    def _vector(name: str, value: object) -> np.ndarray:
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            arr = np.full(5, float(arr))
        if arr.shape != (5,):
            raise DimensionError(f"{name} must be a scalar or have shape (5,), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise ParameterError(f"{name} must be finite and > 0, got {arr.tolist()}")
        return arr

    @property
    def N(self) -> int:
        """Number of followers."""
        return self.net.N

    # ------------------------------------------------------------------ observer (local laws)
    def observer_rate(self, xhat: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Right-hand side of the observer from the local disagreement ``y`` (rows, 5)."""
        drift = np.column_stack([xhat[:, 3] * np.cos(xhat[:, 2]), xhat[:, 3] * np.sin(xhat[:, 2]), xhat[:, 4],
                                 np.zeros(xhat.shape[0]), np.zeros(xhat.shape[0])])  # fmt: skip
        return drift + self.rho * np.sign(y) + self.sigma * np.sign(y) * y * y

    def observer_gains(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-component ``(rho, sigma)``, each (5,)."""
        return self.rho.copy(), self.sigma.copy()

    def observer_predict(self, t: float, h: float, xhat: np.ndarray) -> np.ndarray:
        """Drift over ``h``: the estimated leader moves on its exact arc with its estimated speeds (rows, 5)."""
        out = np.array(xhat, dtype=float, copy=True)
        with np.errstate(over="ignore", invalid="ignore"):
            out[:, :3] = exact_step(xhat[:, :3], xhat[:, 3:5], h)
        return out

    def references(self, xh: np.ndarray, rows: Any = None) -> np.ndarray:
        """Each follower's reference: its estimate shifted by its offset (rows, 5)."""
        ref = np.array(xh, dtype=float, copy=True)
        off = self.offsets if rows is None else self.offsets[rows]
        ref[:, :2] += off
        return ref

    def reference_offset(self) -> np.ndarray:
        """Offsets ``(delta_i, 0, 0, 0)`` (N, 5) of each follower's reference from the leader state."""
        return np.column_stack([self.offsets, np.zeros((self.N, 3))])

    def describe(self) -> dict[str, Any]:
        """Parameters for the result metadata."""
        return {"protocol": self.name, **self.describe_law(), "network": self.net.to_dict(), "eps": self.eps,
                "eps_design": self.eps_design, "rho": self.rho.tolist(), "sigma": self.sigma.tolist(),
                "u0_max": self.u0_max.tolist(), "offsets": self.offsets.tolist(),
                "saturate": self.plant_limits is not None, "strict": self.strict,
                "lambda_min": self.net.lambda_min, "lambda_max": self.net.lambda_max}  # fmt: skip

    def sampled_agent(self, T: float, scheme: str, leader_input: Callable | None = None, xhat0: Any = None) -> Any:
        """Return the sampled-data agent (:class:`~dmpc.fixedtime.agents.BoundedConsensusAgent`)."""
        from .agents import BoundedConsensusAgent

        return BoundedConsensusAgent(self, T, scheme, xhat0=xhat0)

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
        """Simulate the followers, the leader and the observers (see :meth:`BoundedUnicycleTracking.simulate`).

        ``x0`` is (N, 3) or (N, 5); ``xhat0`` (N, 5) the initial estimates (default each
        follower's own state); ``rounds`` the exchange rounds per sample (default 30).
        ``meta["settling_bound"]`` adds ``T_o``; the followers' references at ``T_o`` are
        taken from the leader's state then.
        """
        x = _validate_states("x0", x0, self.net.N)
        lx = _leader_state(leader_x0)
        ui = leader_input if leader_input is not None else (lambda t: np.zeros(2))
        _fixed_steps(kwargs, sample_period)
        adapter = _ConsensusAdapter(self, ui, 1e-3 if dt is None else float(dt))
        res = _engine_simulate(adapter, x, lx, t_final, ui, disturbance, xhat0, dt, sample_period, scheme,
                               rounds=rounds, **kwargs)  # fmt: skip
        res.meta["capped_steps"] = adapter.capped
        res.extras["reference_offset"] = self.reference_offset()
        k_o = int(np.searchsorted(res.t, self.observer_time - 1e-12))
        k_o = min(k_o, res.t.size - 1)
        refs = self.references(np.broadcast_to(res.x_leader[k_o], (self.N, 5)))
        return self._finish(res, refs, x, sample_period)

    def bound_for(self, x0: np.ndarray, ref0: np.ndarray, v_ref: tuple[float, float], h: float = 0.0) -> np.ndarray:
        """Bound from the followers' states (still at ``x0`` until ``T_o``) and their references at ``T_o``."""
        return self.law.settling_bound(x0[:, :3], ref0, v_ref, h) + self.observer_time


def path_errors(res: FixedTimeResult, offsets: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Path-frame errors ``z1, d, psi`` (K, N) of a bounded run (references: the leader plus ``offsets``)."""
    K, N = res.x.shape[:2]
    off = np.zeros((N, 2)) if offsets is None else np.asarray(offsets, dtype=float)
    out = {key: np.empty((K, N)) for key in ("z1", "d", "psi")}
    for k in range(K):
        ref = np.broadcast_to(res.x_leader[k], (N, 5)).copy()
        ref[:, :2] += off
        fc = frenet_coordinates(res.x[k, :, :3], ref)
        for key in out:
            out[key][k] = fc[key]
    return out
