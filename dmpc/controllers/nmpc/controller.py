"""Nonlinear MPC of one unicycle with CasADi and IPOPT (SPEC section 7).

The optimal control problem solved at every step, from the measured pose
``x(k)``, over the horizon ``Hp`` (predictions indexed ``1..Hp``)::

    min   sum_{l=1}^{Hp-1} |X_l - r_l|_Q^2 + |X_Hp - r_Hp|_Qf^2
        + sum_{l=0}^{Hp-1} |U_l - u_ref,l|_R^2 + |U_l - U_{l-1}|_S^2      (U_{-1} = u(k-1))
        + c sum_{l=1}^{Hp-1} |p_l - p^own_l|^2                                (optional)
        + rho_1 sum s + rho_2 sum s^2
    s.t.  X_0 = x(k),  X_{l+1} = F_RK4(X_l, U_l)
          v_min <= v_l <= v_max,  omega_min <= omega_l <= omega_max
          dv_min <= v_l - v_{l-1} <= dv_max  (and the same for omega; optional)
          a_j (|p_l - q_{j,l}|^2 - (d_min + margin)^2) + s_{l,j} >= 0,  s >= 0   (optional)

``r`` are the reference poses (built by the agent from its neighbours'
messages and the formation offsets), ``q_j`` the predicted positions of the
neighbours ``j`` (``a_j = 1`` for the slots in use, 0 otherwise).  The
collision constraint is soft: the slack ``s`` (m^2) is penalised with an L1
weight (an exact penalty once it exceeds the constraint multipliers) plus a
small quadratic one, so the NLP is always feasible.

With ``shooting="multiple"`` the decision vector holds ``X`` and ``U``
(dynamics as equality constraints); with ``shooting="single"`` only ``U``
(the states are the RK4 rollout).  The NLP is built once, with the current
pose, the previous input, the references, the neighbours' paths and the
agent's own broadcast path (``p^own``, consistency term) as parameters, and
re-solved every step; a warm start is the previous primal and
dual solution shifted by one stage (:meth:`UnicycleNMPC.shift`).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ...errors import DimensionError, ParameterError, ParameterTypeError
from ...plants.kinematics import OMEGA_MAX, V_HARDWARE_MAX, V_SAFE, casadi_rk4, rk4_step, rollout
from ...validation import as_array, as_bounds, positive_float, positive_int
from . import team
from .objective import avoidance_residuals, objective, parameter_offsets, parameter_symbols
from .options import check_solver_options, dmpc_options
from .solution import NMPCInfo, NMPCSolution
from .team import NMPCWorkspace
from .team_rti import TeamRTI

__all__ = ["NMPCInfo", "NMPCSettings", "NMPCSolution", "UnicycleNMPC"]

#: Largest horizon of the NMPC (the NLP is built symbolically, stage by stage; the RTI's condensed prediction
#: matrix is (3 Hp, 2 Hp)): a horizon beyond it would take minutes and gigabytes before the first step.
MAX_HP = 500

#: Largest violation of the input and rate bounds a successful plan may have (IPOPT relaxes its bounds by
#: ``bound_relax_factor = 1e-8``; the QPs of the RTI mode meet them to 1e-9).
BOUND_TOL = 1e-7

#: IPOPT return statuses accepted as a usable solution.
ACCEPTED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")

#: Solution methods: the NLP solved by IPOPT, or one real-time iteration (Gauss-Newton SQP step, :mod:`.rti`).
METHODS = ("ipopt", "rti")

#: Options passed to ``nlpsol`` itself (everything else goes to IPOPT).
_NLPSOL_KEYS = {"print_time", "expand", "verbose", "record_time", "error_on_fail", "calc_lam_p", "calc_lam_x"}

_IPOPT_DEFAULTS: dict[str, Any] = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
    "ipopt.max_iter": 200,
    "ipopt.tol": 1e-6,
    "ipopt.acceptable_tol": 1e-4,
    "ipopt.acceptable_iter": 5,
}

_IPOPT_WARM: dict[str, Any] = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-6,
    "ipopt.warm_start_slack_bound_push": 1e-6,
    "ipopt.warm_start_mult_bound_push": 1e-6,
    "ipopt.mu_init": 1e-4,
}


def _weight(name: str, value: object, size: int, default: np.ndarray) -> np.ndarray:
    """Return a symmetric PSD weight matrix from ``None``, a diagonal (size,) or a (size, size) array."""
    if value is None:
        return default.copy()
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape == (size,):
        arr = np.diag(arr)
    if arr.shape != (size, size):
        raise DimensionError(
            f"{name} must be None, a scalar, shape ({size},) or ({size}, {size}), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite")
    if not np.allclose(arr, arr.T):
        raise ParameterError(f"{name} must be symmetric")
    if np.linalg.eigvalsh(arr).min() < -1e-12:
        raise ParameterError(f"{name} must be positive semidefinite")
    return arr


def _input_box(name: str, value: object, hard: float | None) -> tuple[float, float]:
    """Validate a scalar bound ``b`` (-> ``(-b, b)``) or a ``(lower, upper)`` pair with ``lower < 0 < upper``."""
    if value is None:
        raise ParameterError(f"{name} is required (a bound b > 0 or a (lower, upper) pair)")
    if np.ndim(value) == 0:
        b = positive_float(name, value)
        lo, hi = -b, b
    else:
        box = as_bounds(name, value, 1)
        assert box is not None
        lo, hi = float(box[0][0]), float(box[1][0])
    if not hi > 0:
        raise ParameterError(f"{name}: the upper bound must be > 0, got {hi:g}")
    if not lo < hi or not np.isfinite(lo) or not np.isfinite(hi):
        raise ParameterError(f"{name} must be a finite pair with lower < upper, got ({lo:g}, {hi:g})")
    if lo > 0:
        raise ParameterError(f"{name}: the lower bound must be <= 0 (zero input must be admissible), got {lo:g}")
    if hard is not None and max(abs(lo), abs(hi)) > hard:
        raise ParameterError(f"{name} exceeds the hardware limit {hard:g}: got ({lo:g}, {hi:g})")
    return lo, hi


def _rate_box(name: str, value: object) -> tuple[float, float] | None:
    """Validate an optional per-step increment bound (symmetric scalar or pair containing 0)."""
    if value is None:
        return None
    if np.ndim(value) == 0:
        b = positive_float(name, value)
        return -b, b
    box = as_bounds(name, value, 1)
    assert box is not None
    lo, hi = float(box[0][0]), float(box[1][0])
    if not (lo <= 0 <= hi) or lo == hi:
        raise ParameterError(f"{name} must contain 0 strictly inside or on its edge, got ({lo:g}, {hi:g})")
    return lo, hi


@dataclass(frozen=True)
class NMPCSettings:
    """Validated settings of :class:`UnicycleNMPC` (see its parameters).

    Weights are stored as (3, 3) / (2, 2) arrays, bounds as ``(lower, upper)``
    floats; rate bounds are increments per sampling step.
    """

    T: float = 0.1
    Hp: int = 20
    Q: Any = None
    R: Any = None
    Qf: Any = None
    S: Any = None
    v_bounds: Any = V_SAFE
    omega_bounds: Any = OMEGA_MAX
    dv_bounds: Any = None
    domega_bounds: Any = None
    shooting: str = "multiple"
    collision_radius: float | None = None
    max_neighbors: int = 4
    collision_margin: float = 0.05
    slack_weight: float = 1e3
    substeps: int = 1
    solver_options: Mapping[str, Any] = field(default_factory=dict)
    feedforward: bool = True
    warm_start: bool = True
    consistency: float = 0.0
    restarts: bool = True
    slack_tol: float = 1e-3
    keep_right: float = 0.0
    keep_right_range: float = 1.5
    method: str = "ipopt"

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "T", positive_float("T", self.T))
        put(self, "Hp", positive_int("Hp", self.Hp, minimum=2))
        if self.Hp > MAX_HP:
            raise ParameterError(f"Hp must be at most {MAX_HP} for the unicycle NMPC (its NLP and the RTI's "
                                 f"condensed matrices grow with Hp and Hp^2), got {self.Hp}")  # fmt: skip
        put(self, "Q", _weight("Q", self.Q, 3, np.diag([10.0, 10.0, 1.0])))
        put(self, "R", _weight("R", self.R, 2, np.diag([0.5, 0.1])))
        put(self, "Qf", _weight("Qf", self.Qf, 3, 5.0 * self.Q))
        put(self, "S", _weight("S", self.S, 2, np.diag([0.5, 1.0])))
        put(self, "v_bounds", _input_box("v_bounds", self.v_bounds, V_HARDWARE_MAX))
        put(self, "omega_bounds", _input_box("omega_bounds", self.omega_bounds, None))
        put(self, "dv_bounds", _rate_box("dv_bounds", self.dv_bounds))
        put(self, "domega_bounds", _rate_box("domega_bounds", self.domega_bounds))
        if self.shooting not in ("multiple", "single"):
            raise ParameterError(f"shooting must be 'multiple' or 'single', got {self.shooting!r}")
        if self.collision_radius is not None:
            put(self, "collision_radius", positive_float("collision_radius", self.collision_radius))
        put(self, "max_neighbors", positive_int("max_neighbors", self.max_neighbors, minimum=1))
        put(self, "collision_margin", positive_float("collision_margin", self.collision_margin, strict=False))
        put(self, "slack_weight", positive_float("slack_weight", self.slack_weight))
        put(self, "substeps", positive_int("substeps", self.substeps))
        if not isinstance(self.solver_options, Mapping):
            raise ParameterError(f"solver_options must be a mapping, got {type(self.solver_options).__name__}")
        put(self, "solver_options", dict(self.solver_options))
        for name in ("feedforward", "warm_start", "restarts"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ParameterError(f"{name} must be True or False, got {getattr(self, name)!r}")
            put(self, name, bool(getattr(self, name)))
        put(self, "consistency", positive_float("consistency", self.consistency, strict=False))
        put(self, "slack_tol", positive_float("slack_tol", self.slack_tol))
        put(self, "keep_right", positive_float("keep_right", self.keep_right, strict=False))
        put(self, "keep_right_range", positive_float("keep_right_range", self.keep_right_range))
        if self.method not in METHODS:
            raise ParameterError(f"method must be one of {METHODS}, got {self.method!r}")
        put(self, "_dmpc", dmpc_options(self.solver_options))

    @property
    def step_tol(self) -> float:
        """Largest inf-norm of the last RTI input step of a solved plan (``solver_options["dmpc.step_tol"]``)."""
        return self._dmpc["step_tol"]  # type: ignore[attr-defined]

    @property
    def defect_tol(self) -> float:
        """Largest gap between a plan's states and its rollout, m and rad (``"dmpc.defect_tol"``)."""
        return self._dmpc["defect_tol"]  # type: ignore[attr-defined]

    @property
    def max_iter(self) -> int:
        """Gauss-Newton QPs per RTI solve (``"dmpc.max_iter"``)."""
        return self._dmpc["max_iter"]  # type: ignore[attr-defined]

    @property
    def fallback(self) -> str:
        """What an unsolved RTI solve turns to: ``"ipopt"`` or ``"none"`` (``"dmpc.fallback"``)."""
        return self._dmpc["fallback"]  # type: ignore[attr-defined]

    @property
    def u_lower(self) -> np.ndarray:
        """``(v_min, omega_min)``."""
        return np.array([self.v_bounds[0], self.omega_bounds[0]])

    @property
    def u_upper(self) -> np.ndarray:
        """``(v_max, omega_max)``."""
        return np.array([self.v_bounds[1], self.omega_bounds[1]])

    @property
    def rate_bounded(self) -> bool:
        """Whether any increment bound is set."""
        return self.dv_bounds is not None or self.domega_bounds is not None

    @property
    def du_lower(self) -> np.ndarray:
        """Lower increment bounds per step (``-inf`` when unbounded)."""
        return np.array([-np.inf if b is None else b[0] for b in (self.dv_bounds, self.domega_bounds)])

    @property
    def du_upper(self) -> np.ndarray:
        """Upper increment bounds per step (``inf`` when unbounded)."""
        return np.array([np.inf if b is None else b[1] for b in (self.dv_bounds, self.domega_bounds)])

    def describe(self) -> dict[str, Any]:
        """JSON-able description (bounds in the ``u_bounds``/``du_bounds`` form of the result checks)."""
        return {
            "type": "UnicycleNMPC",
            "T": self.T,
            "Hp": self.Hp,
            "Q": self.Q.tolist(),
            "R": self.R.tolist(),
            "Qf": self.Qf.tolist(),
            "S": self.S.tolist(),
            "v_bounds": list(self.v_bounds),
            "omega_bounds": list(self.omega_bounds),
            "dv_bounds": None if self.dv_bounds is None else list(self.dv_bounds),
            "domega_bounds": None if self.domega_bounds is None else list(self.domega_bounds),
            "u_bounds": [self.u_lower.tolist(), self.u_upper.tolist()],
            "du_bounds": [self.du_lower.tolist(), self.du_upper.tolist()] if self.rate_bounded else None,
            "x_bounds": None,
            "shooting": self.shooting,
            "collision_radius": self.collision_radius,
            "max_neighbors": self.max_neighbors,
            "collision_margin": self.collision_margin,
            "slack_weight": self.slack_weight,
            "substeps": self.substeps,
            "solver_options": {k: v for k, v in self.solver_options.items()},
            "feedforward": self.feedforward,
            "warm_start": self.warm_start,
            "consistency": self.consistency,
            "restarts": self.restarts,
            "slack_tol": self.slack_tol,
            "keep_right": self.keep_right,
            "keep_right_range": self.keep_right_range,
            "method": self.method,
        }


class UnicycleNMPC:
    """Nonlinear MPC of a unicycle, built once with CasADi ``nlpsol`` (IPOPT) and re-solved each step.

    Parameters
    ----------
    T : float
        Sampling period, seconds (Minilab: 0.1).
    Hp : int
        Horizon (>= 2 steps).
    Q, R, Qf : array_like, optional
        Stage weights of the pose error (3, 3) (default ``diag(10, 10, 1)``),
        of the input error ``u - u_ref`` (2, 2) (default ``diag(0.5, 0.1)``),
        and the terminal pose weight (default ``5 Q``).  A (3,) / (2,)
        vector means a diagonal matrix.
    v_bounds : float or (float, float)
        ``|v| <= b`` or ``(v_min, v_max)`` in m/s; ``v_max > 0``, ``v_min <= 0``
        and both within the Minilab hardware limit 1.5 m/s (default 0.8).
    omega_bounds : float or (float, float)
        Same for ``omega`` in rad/s (default 2.0, see
        :data:`~dmpc.plants.kinematics.OMEGA_MAX`).
    dv_bounds, domega_bounds : float or (float, float), optional
        Bounds on the increments ``v(k) - v(k-1)`` (m/s per step) and
        ``omega(k) - omega(k-1)`` (rad/s per step); none by default.
    shooting : {"multiple", "single"}
        Transcription (see the module docstring).
    collision_radius : float, optional
        The minimum distance ``d_min`` (m) between robot centres; enables the
        soft avoidance constraints against up to ``max_neighbors`` neighbours.
    solver_options : dict, optional
        IPOPT options (``"max_iter"``, ``"ipopt.max_iter"`` or ``{"ipopt": {...}}``),
        ``nlpsol`` options (``"print_time"``, ...), merged over the defaults, and
        dmpc's own: ``"dmpc.step_tol"`` (1e-3), ``"dmpc.defect_tol"`` (1e-4),
        ``"dmpc.max_iter"`` (30), ``"dmpc.fallback"`` (``"ipopt"`` or ``"none"``)
        of the RTI status rule (the defect tolerance also checks IPOPT's plans).
        Every name and value is checked at construction
        (:mod:`~dmpc.controllers.nmpc.options`: a typo is a ``ParameterError``
        with a did-you-mean).
    S : array_like, optional
        Weight (2, 2) of the input increments (default ``diag(0.5, 1.0)``).
    max_neighbors : int
        Number of neighbour slots of the avoidance constraints (default 4).
    collision_margin : float
        Added to ``d_min`` in the predicted constraints (m, default 0.05): the
        neighbours' predictions are one step old (Jacobi update), so the
        realised distance can fall slightly below the planned one.
    slack_weight : float
        L1 weight ``rho_1`` of the slack (``rho_2 = rho_1 / 10``), default 1e3.
    substeps : int
        RK4 steps per sampling period in the prediction model (default 1).
    feedforward : bool
        In a team, use the input implied by the reference path as ``u_ref`` of
        the weight ``R`` (default ``True``).
    warm_start : bool
        In a team, warm-start every solve from the agent's shifted previous
        solution (cold starts otherwise).
    consistency : float
        Weight (1/m^2) of the deviation from the path the agent broadcast at the
        previous step (0: off); see :meth:`solve`.
    restarts : bool
        When a solution uses avoidance slack above ``slack_tol`` (m^2), re-solve
        from a straight and two swerving initial guesses and keep the best.
    slack_tol : float
        Slack threshold of the restarts, m^2.
    keep_right : float
        Right-hand traffic rule (m, 0: off): while a robot to avoid is ahead
        within ``keep_right_range``, the agent's reference positions are shifted
        this far to the right of its heading.  Symmetric encounters (a swap of
        robots across a circle) otherwise stop in a deadlock where every
        robot's straight path is blocked.
    keep_right_range : float
        Distance (m) within which a robot ahead triggers ``keep_right``.
    method : {"ipopt", "rti"}
        ``"ipopt"`` (default): the NLP solved to convergence by IPOPT.
        ``"rti"``: the real-time iteration of :mod:`~dmpc.controllers.nmpc.rti`,
        Gauss-Newton SQP steps from the warm start (one per sample while the
        problem changes little), the condensed QP solved by DAQP, "solved" only
        when the step norm and the dynamics defect are within their tolerances
        (:mod:`~dmpc.controllers.nmpc.sqp`; otherwise the solve is globalised,
        and falls back to IPOPT after ``dmpc.max_iter`` QPs); much faster
        (docs/nmpc.md).

    Raises
    ------
    ParameterError, DimensionError
        Invalid settings (the message names the parameter).
    ImportError
        CasADi is not installed (``pip install 'dmpc[nmpc]'``).
    """

    def __init__(
        self,
        T: float = 0.1,
        Hp: int = 20,
        Q: object = None,
        R: object = None,
        Qf: object = None,
        v_bounds: object = V_SAFE,
        omega_bounds: object = OMEGA_MAX,
        dv_bounds: object = None,
        domega_bounds: object = None,
        shooting: str = "multiple",
        collision_radius: float | None = None,
        solver_options: Mapping[str, Any] | None = None,
        *,
        S: object = None,
        max_neighbors: int = 4,
        collision_margin: float = 0.05,
        slack_weight: float = 1e3,
        substeps: int = 1,
        feedforward: bool = True,
        warm_start: bool = True,
        consistency: float = 0.0,
        restarts: bool = True,
        slack_tol: float = 1e-3,
        keep_right: float = 0.0,
        keep_right_range: float = 1.5,
        method: str = "ipopt",
    ) -> None:
        self.settings = NMPCSettings(
            T, Hp, Q, R, Qf, S, v_bounds, omega_bounds, dv_bounds, domega_bounds, shooting, collision_radius,
            max_neighbors, collision_margin, slack_weight, substeps, solver_options or {}, feedforward, warm_start,
            consistency, restarts, slack_tol, keep_right, keep_right_range, method,
        )  # fmt: skip
        try:
            import casadi  # noqa: F401
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("UnicycleNMPC needs CasADi: pip install 'dmpc[nmpc]'") from exc
        self._build()

    # ------------------------------------------------------------------ properties
    @property
    def T(self) -> float:
        """Sampling period, seconds."""
        return self.settings.T

    @property
    def Hp(self) -> int:
        """Horizon length."""
        return self.settings.Hp

    @property
    def M(self) -> int:
        """Neighbour slots of the avoidance constraints (0 without avoidance)."""
        return self.settings.max_neighbors if self.settings.collision_radius is not None else 0

    def describe(self) -> dict[str, Any]:
        """JSON-able description of the settings (:func:`dmpc.controllers.build` inverts it)."""
        return self.settings.describe()

    def batch_decider(self) -> Any:
        """Return the team step of agents sharing this controller (:class:`~dmpc.strategies.Batched`).

        The RTI mode has one (:class:`~dmpc.controllers.nmpc.team_rti.TeamRTI`, which raises
        :class:`~dmpc.errors.ParameterError` naming ``collision_radius`` with avoidance constraints); the
        IPOPT mode has none (``None``).
        """
        if self.settings.method != "rti":
            return None
        return TeamRTI(self)

    # ------------------------------------------------------------------ the Controller contract
    kind = "unicycle-nmpc"
    n = 3
    m = 2
    #: The team agrees on positions ``(x, y)``; formation offsets are (N, 2).
    p = 2
    exchange = "plan"
    #: ``output`` of stacked poses (..., 3) is, row for row, ``output`` of each pose (a selection of columns).
    output_by_rows = True
    #: The shared output (positions) is not the state (poses): messages carry both (said here, not left to a
    #: ``getattr`` default, which raises and catches an ``AttributeError`` in every message).
    output_is_state = False
    record_fields: Mapping[str, tuple[int, ...]] = {"reference": (3,), "slack": ()}
    state_names = ("x", "y", "theta")
    output_names = ("x", "y")
    input_names = ("v", "omega")
    state_units = ("m", "m", "rad")
    output_units = ("m", "m")
    input_units = ("m/s", "rad/s")

    @property
    def avoids_collisions(self) -> bool:
        """Whether the NLP has avoidance constraints (``collision_radius`` set)."""
        return self.settings.collision_radius is not None

    def output(self, x: np.ndarray) -> np.ndarray:
        """Positions ``(x, y)`` of poses (..., 3)."""
        return (x if type(x) is np.ndarray else np.asarray(x))[..., :2]

    def workspace(self, **options: Any) -> Any:
        """Return a new per-agent workspace (the warm start); IPOPT solves, so no ``solver`` option applies."""
        bad = sorted(k for k, v in options.items() if v not in (None, False, {}))
        if bad:
            raise ParameterError(f"UnicycleNMPC does not take the loop option(s) {bad} (it solves with IPOPT; "
                                 "pass IPOPT options as solver_options= to the controller)")  # fmt: skip
        return NMPCWorkspace()

    def reference(self, agent: Any, inbox: Any) -> Any:
        """Return the reference poses and the robots to avoid, from the agent's inbox (an ``NMPCReference``)."""
        return team.reference(self, agent, inbox)

    def decide(self, agent: Any, reference: Any) -> tuple[Any, Any]:
        """Solve the agent's NLP with its warm start (and restarts)."""
        return team.decide(self, agent, reference)

    def fallback(self, agent: Any) -> Any:
        """Return the shifted previous plan, or a stop within the rate bounds."""
        return team.fallback(self, agent)

    def observe(self, agent: Any, u: np.ndarray, x_next: np.ndarray) -> None:
        """No estimator."""

    def message_extras(self, agent: Any) -> dict[str, np.ndarray]:
        """Nothing besides the pose and the predicted poses."""
        return {}

    def plant(self) -> Any:
        """Return the exact unicycle kinematics (arcs with inputs held over ``T``)."""
        from ...plants.unicycle import UnicyclePlant

        return UnicyclePlant()

    # ------------------------------------------------------------------ NLP construction
    def _build(self) -> None:
        import casadi as ca

        s = self.settings
        Hp, M = s.Hp, self.M
        F = casadi_rk4(s.T, s.substeps)
        self._F = F
        multiple = s.shooting == "multiple"
        nX = 3 * (Hp + 1) if multiple else 0
        nU, nS = 2 * Hp, M * Hp
        self._offsets = (0, nX, nX + nU, nX + nU + nS)
        w = ca.SX.sym("w", nX + nU + nS)
        U = [w[nX + 2 * k : nX + 2 * k + 2] for k in range(Hp)]
        slack = [[w[nX + nU + k * M + j] for j in range(M)] for k in range(Hp)]

        p, blocks = parameter_symbols(Hp, M)
        p_x0, p_uprev = blocks["x0"], blocks["u_prev"]
        self._np = int(p.numel())
        self._poffsets = parameter_offsets(Hp, M)

        g: list[Any] = []
        lbg: list[np.ndarray] = []
        ubg: list[np.ndarray] = []
        blocks_g: list[tuple[str, int, int]] = []  # (name, stages, rows)

        if multiple:
            X = [w[3 * k : 3 * k + 3] for k in range(Hp + 1)]
            g.append(X[0] - p_x0)
            lbg.append(np.zeros(3))
            ubg.append(np.zeros(3))
            blocks_g.append(("init", 1, 3))
            for k in range(Hp):
                g.append(X[k + 1] - F(X[k], U[k]))
            lbg.append(np.zeros(3 * Hp))
            ubg.append(np.zeros(3 * Hp))
            blocks_g.append(("dynamics", Hp, 3))
        else:
            X = [p_x0]
            for k in range(Hp):
                X.append(F(X[k], U[k]))

        if s.rate_bounded:
            for k in range(Hp):
                g.append(U[k] - (p_uprev if k == 0 else U[k - 1]))
            lbg.append(np.tile(s.du_lower, Hp))
            ubg.append(np.tile(s.du_upper, Hp))
            blocks_g.append(("rate", Hp, 2))

        if M:
            for k, row in enumerate(avoidance_residuals(s, M, X, blocks)):
                for j, h in enumerate(row):
                    g.append(h + slack[k][j])
            lbg.append(np.zeros(M * Hp))
            ubg.append(np.full(M * Hp, np.inf))
            blocks_g.append(("collision", Hp, M))

        J = objective(s, X, U, slack, blocks)

        gg = ca.vertcat(*g) if g else ca.SX(0, 1)
        self._lbg = np.concatenate(lbg) if lbg else np.zeros(0)
        self._ubg = np.concatenate(ubg) if ubg else np.zeros(0)
        self._blocks = blocks_g
        lbx = np.concatenate([np.full(nX, -np.inf), np.tile(s.u_lower, Hp), np.zeros(nS)])
        ubx = np.concatenate([np.full(nX, np.inf), np.tile(s.u_upper, Hp), np.full(nS, np.inf)])
        self._lbx, self._ubx = lbx, ubx
        nlp = {"x": w, "p": p, "f": J, "g": gg}
        user = check_solver_options(s.solver_options, _NLPSOL_KEYS)
        opts = {**_IPOPT_DEFAULTS, **user}
        warm_opts = {**opts, **_IPOPT_WARM, **{k: v for k, v in user.items() if k in _IPOPT_WARM}}
        try:
            self._cold = ca.nlpsol("nmpc_cold", "ipopt", nlp, opts)
            self._warm = ca.nlpsol("nmpc_warm", "ipopt", nlp, warm_opts)
        except RuntimeError as exc:  # an option CasADi or IPOPT refuses that the checks above let through
            raise ParameterError(f"solver_options {dict(s.solver_options)!r} were refused by CasADi/IPOPT: "
                                 f"{_last_line(exc)}") from exc  # fmt: skip
        if user:
            _probe(ca, opts)
        self._traj = ca.Function("trajectory", [w, p], [ca.horzcat(*X).T])
        from .objective import true_cost_function, weight_values

        #: Rollout, true cost and slacks of a plan (the check of every solution; see :mod:`.objective`).
        self._true = true_cost_function(s, M)
        self._weights = weight_values(s)
        self._rti = None
        if s.method == "rti":
            from .rti import RTISolver

            self._rti = RTISolver(s, M)

    # ------------------------------------------------------------------ parameters
    def _parameters(
        self,
        x: np.ndarray,
        reference: object,
        u_prev: object,
        u_ref: object,
        neighbors: object,
        own_plan: object = None,
        consistency: float = 0.0,
    ) -> tuple[np.ndarray, np.ndarray]:
        fast = self._parameters_fast(x, reference, u_prev, u_ref, neighbors, own_plan, consistency)
        if fast is not None:
            return fast
        Hp, M = self.Hp, self.M
        x = as_array("x", x, (3,))
        ref = as_array("reference", reference, (None,) if np.ndim(reference) == 1 else (Hp, 3))
        if ref.ndim == 1:
            ref = np.tile(as_array("reference", ref, (3,)), (Hp, 1))
        up = np.zeros(2) if u_prev is None else as_array("u_prev", u_prev, (2,))
        ur = np.zeros((Hp, 2)) if u_ref is None else as_array("u_ref", u_ref, (Hp, 2))
        nb = np.zeros((M, Hp, 2))
        act = np.zeros(M)
        if neighbors is not None and M:
            q = np.asarray(neighbors, dtype=float)
            if q.ndim == 2:
                q = as_array("neighbors", q, (None, 2))[:, None, :].repeat(Hp, axis=1)
            q = as_array("neighbors", q, (None, Hp, 2))
            if q.shape[0] > M:
                raise DimensionError(
                    f"neighbors has {q.shape[0]} robots, the controller was built for max_neighbors={M}"
                )
            nb[: q.shape[0]] = q
            act[: q.shape[0]] = 1.0
        elif neighbors is not None:
            as_array("neighbors", neighbors, (None,) * np.ndim(neighbors))
        own = np.zeros((Hp, 2)) if own_plan is None else as_array("own_plan", own_plan, (Hp, 2))
        cw = 0.0 if own_plan is None else positive_float("consistency", consistency, strict=False)
        p = np.concatenate([x, up, ref.reshape(-1), ur.reshape(-1), nb.reshape(-1), act, own.reshape(-1), [cw]])
        return p, x

    def _parameters_fast(
        self,
        x: object,
        reference: object,
        u_prev: object,
        u_ref: object,
        neighbors: object,
        own_plan: object,
        consistency: float,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Return the parameter vector of :meth:`_parameters` for float arrays of the exact shapes, else ``None``.

        The common case of a closed loop (pose (3,), reference (Hp, 3), previous input (2,), feedforward
        (Hp, 2), no neighbours, optional own plan (Hp, 2)): the blocks are written into one new vector
        and checked for finiteness at once.  Anything else (other shapes or types, neighbours, a
        non-finite entry) returns ``None`` and the validating path builds the vector, raising the error
        that names the parameter.
        """
        Hp = self.Hp
        if neighbors is not None or not (_plain(x, (3,)) and _plain(reference, (Hp, 3))):
            return None
        o = self._poffsets
        p = np.zeros(self._np)
        p[0:3] = x
        p[o[2] : o[3]] = reference.reshape(-1)
        if u_prev is not None:
            if not _plain(u_prev, (2,)):
                return None
            p[3:5] = u_prev
        if u_ref is not None:
            if not _plain(u_ref, (Hp, 2)):
                return None
            p[o[3] : o[4]] = u_ref.reshape(-1)
        if own_plan is not None:
            if not _plain(own_plan, (Hp, 2)) or type(consistency) not in (float, int):
                return None
            if not consistency >= 0:
                return None
            p[o[6] : o[7]] = own_plan.reshape(-1)
            p[o[7]] = consistency
        if not np.isfinite(p).all():
            return None
        return p, p[0:3]

    def initial_guess(self, x: object) -> NMPCSolution:
        """Cold start: the pose held over the horizon, zero inputs and slacks."""
        x = as_array("x", x, (3,))
        return NMPCSolution(np.tile(x, (self.Hp + 1, 1)), np.zeros((self.Hp, 2)), np.zeros((self.Hp, self.M)))

    def guess_from_inputs(self, x: object, U: object) -> NMPCSolution:
        """Primal guess (no multipliers) from inputs ``U`` (Hp, 2): their RK4 rollout from pose ``x``."""
        x = as_array("x", x, (3,))
        U = np.clip(as_array("U", U, (self.Hp, 2)), self.settings.u_lower, self.settings.u_upper)
        X = np.vstack([x[None, :], rollout(x, U, self.T, self.settings.substeps)])
        return NMPCSolution(X, U, np.zeros((self.Hp, self.M)))

    def _pack(self, sol: NMPCSolution) -> np.ndarray:
        parts = [sol.X.reshape(-1)] if self.settings.shooting == "multiple" else []
        return np.concatenate([*parts, sol.U.reshape(-1), sol.slack.reshape(-1)])

    def _unpack(
        self, wv: np.ndarray, p: np.ndarray, lam_x: np.ndarray | None, lam_g: np.ndarray | None
    ) -> NMPCSolution:
        o = self._offsets
        U = wv[o[1] : o[2]].reshape(self.Hp, 2)
        slack = wv[o[2] : o[3]].reshape(self.Hp, self.M)
        # Multiple shooting: the state variables; single shooting: the RK4 rollout of U.
        X = np.asarray(self._traj(wv, p)).reshape(self.Hp + 1, 3)
        return NMPCSolution(X, U, slack, lam_x, lam_g)

    # ------------------------------------------------------------------ warm start
    def shift(self, solution: NMPCSolution, x: object = None) -> NMPCSolution:
        """Shift a solution by one stage (the warm start of the next step).

        ``U`` loses its first input and repeats its last; ``X`` loses its first
        pose and appends the RK4 step of the last pose under the last input (its
        first pose is replaced by ``x`` when given); slacks and the multipliers
        of each constraint block are shifted the same way.

        Parameters
        ----------
        solution : NMPCSolution
            A previous solution of this controller.
        x : array_like, shape (3,), optional
            The newly measured pose.

        Returns
        -------
        NMPCSolution
        """
        solution = self._check_solution("solution", solution)
        U = _shift_rows(solution.U)
        if self._rti is not None:  # the same RK4 step in scalar arithmetic (fast path of the RTI mode)
            from .rti import rk4_pose

            last = rk4_pose(solution.X[-1], solution.U[-1], self.T, self.settings.substeps)
        else:
            last = rk4_step(solution.X[-1], solution.U[-1], self.T, self.settings.substeps)
        Xs = solution.X
        X = np.empty(Xs.shape)
        X[:-1] = Xs[1:]
        X[-1] = last
        if x is not None:
            X[0] = x if _plain(x, (3,)) and np.isfinite(x).all() else as_array("x", x, (3,))
        slack = _shift_rows(solution.slack) if self.M else solution.slack
        lam_x = lam_g = None
        if solution.lam_x is not None:
            o = self._offsets
            parts = []
            if self.settings.shooting == "multiple":
                parts.append(_shift_rows(solution.lam_x[o[0] : o[1]].reshape(self.Hp + 1, 3)))
            parts.append(_shift_rows(solution.lam_x[o[1] : o[2]].reshape(self.Hp, 2)))
            parts.append(_shift_rows(solution.lam_x[o[2] : o[3]].reshape(self.Hp, self.M)))
            lam_x = np.concatenate([q.reshape(-1) for q in parts])
        if solution.lam_g is not None:
            out, pos = [], 0
            for _, stages, rows in self._blocks:
                block = solution.lam_g[pos : pos + stages * rows].reshape(stages, rows)
                out.append(_shift_rows(block) if stages > 1 else block)
                pos += stages * rows
            lam_g = np.concatenate([b.reshape(-1) for b in out]) if out else np.zeros(0)
        return NMPCSolution(X, U, slack, lam_x, lam_g)

    # ------------------------------------------------------------------ solve
    def solve(
        self,
        x: object,
        reference: object,
        *,
        u_prev: object = None,
        u_ref: object = None,
        neighbors: object = None,
        warm_start: NMPCSolution | None = None,
        own_plan: object = None,
        consistency: float = 0.0,
    ) -> tuple[np.ndarray, NMPCInfo]:
        """Solve the NLP from pose ``x``.

        Parameters
        ----------
        x : array_like, shape (3,)
            Measured pose ``(x, y, theta)``.
        reference : array_like, shape (3,) or (Hp, 3)
            Reference poses for the predictions ``1..Hp`` (a single pose is held).
            Headings are compared without wrapping: align them to ``x`` first.
        u_prev : array_like, shape (2,), optional
            Input applied at the previous step (rate bounds and weight ``S``); zero by default.
        u_ref : array_like, shape (Hp, 2), optional
            Input reference (feedforward) of the weight ``R``; zero by default.
        neighbors : array_like, shape (M', Hp, 2) or (M', 2), optional
            Predicted (or current, held) positions of ``M' <= max_neighbors``
            neighbours at the prediction times ``1..Hp``; used with ``collision_radius``.
        warm_start : NMPCSolution, optional
            Initial primal (and dual) point, usually ``shift(previous solution, x)``;
            a cold start (pose held, zero inputs) otherwise.
        own_plan : array_like, shape (Hp, 2), optional
            Positions this agent predicted (and broadcast) for the times ``1..Hp``;
            with ``consistency > 0`` the deviation of ``p_1..p_{Hp-1}`` from them is
            penalised, which keeps what the neighbours were told reliable.
        consistency : float
            Weight of that term (1/m^2; 0 disables it).

        Returns
        -------
        plan : numpy.ndarray, shape (Hp, 2)
            Optimal inputs ``(v, omega)`` for ``k..k+Hp-1`` (apply the first).
        info : NMPCInfo
            Status, solve time, iterations, predicted poses and the warm-start point.

        Raises
        ------
        DimensionError, ParameterError
            Wrong shapes or non-finite values (the message names the parameter).
        """
        p, x = self._parameters(x, reference, u_prev, u_ref, neighbors, own_plan, consistency)
        guess = self.initial_guess(x) if warm_start is None else self._check_solution("warm_start", warm_start)
        if self._rti is not None:
            return self._solve_rti(p, guess, warm_start is None)
        if not (np.isfinite(guess.X).all() and np.isfinite(guess.U).all() and np.isfinite(guess.slack).all()):
            # IPOPT from a non-finite point evaluates NaNs: it starts cold instead, and says so.
            U, info = self._solve_ipopt(p, self.initial_guess(x), None)
            return U, replace(info, details={**info.details, "warm_start_refused": "not finite"})
        return self._solve_ipopt(p, guess, warm_start)

    def _check_solution(self, name: str, sol: object) -> NMPCSolution:
        """Return ``sol`` if it is an :class:`NMPCSolution` of this controller's shapes, else raise naming ``name``."""
        if not isinstance(sol, NMPCSolution):
            raise ParameterTypeError(f"{name} must be an NMPCSolution (from info.solution or shift), got "
                                     f"{type(sol).__name__}")  # fmt: skip
        Hp, M = self.Hp, self.M
        shapes = {"X": (np.shape(sol.X), (Hp + 1, 3)), "U": (np.shape(sol.U), (Hp, 2)),
                  "slack": (np.shape(sol.slack), (Hp, M))}  # fmt: skip
        for field_name, (got, want) in shapes.items():
            if got != want:
                raise DimensionError(f"{name} does not match this controller's horizon and neighbour slots: "
                                     f"{name}.{field_name} has shape {got}, expected {want}")  # fmt: skip
        nx = self._offsets[3]
        ng = self._lbg.size
        for field_name, want in (("lam_x", nx), ("lam_g", ng)):
            lam = getattr(sol, field_name)
            if lam is not None and np.shape(lam) != (want,):
                raise DimensionError(f"{name}.{field_name} must have shape ({want},) or be None, got "
                                     f"{np.shape(lam)}")  # fmt: skip
        return sol

    def _solve_ipopt(
        self, p: np.ndarray, guess: NMPCSolution, warm_start: NMPCSolution | None
    ) -> tuple[np.ndarray, NMPCInfo]:
        """Solve the NLP with IPOPT from ``guess`` (with its multipliers when ``warm_start`` has them); check the plan.

        The plan is IPOPT's inputs clipped to the bounds; its predicted states, slacks and cost are those
        of its rollout (:meth:`evaluate`), and it is successful only if IPOPT's status is accepted, the
        point finite and its states within ``defect_tol`` of the rollout (``"ipopt_inconsistent_plan"``
        otherwise).
        """
        w0 = self._pack(guess)
        args: dict[str, Any] = {"x0": w0, "p": p, "lbx": self._lbx, "ubx": self._ubx}
        args.update(lbg=self._lbg, ubg=self._ubg)
        warm = warm_start is not None and warm_start.lam_g is not None and warm_start.lam_x is not None
        if warm:
            args["lam_x0"] = warm_start.lam_x
            args["lam_g0"] = warm_start.lam_g
        solver = self._warm if warm else self._cold
        t0 = time.perf_counter()
        try:
            res = solver(**args)
            elapsed = time.perf_counter() - t0
            stats = solver.stats()
            status = str(stats.get("return_status", "unknown"))
            iterations = int(stats.get("iter_count", 0))
            wv = np.asarray(res["x"]).reshape(-1)
            lam_x = np.asarray(res["lam_x"]).reshape(-1)
            lam_g = np.asarray(res["lam_g"]).reshape(-1)
        except RuntimeError as exc:  # IPOPT aborted (e.g. evaluation error)
            elapsed = time.perf_counter() - t0
            status, iterations = f"exception: {exc}", 0
            wv, lam_x, lam_g = w0, None, None
        finite = bool(np.all(np.isfinite(wv)))
        if not finite:
            wv, lam_x, lam_g = w0, None, None
        sol = self._unpack(wv, p, lam_x, lam_g)
        plan = np.clip(sol.U, self.settings.u_lower, self.settings.u_upper)
        X, cost, slack = self.evaluate(p, plan)
        defect = float(np.max(np.abs(sol.X[1:] - X[1:]))) if finite else float("nan")
        violation = self.bound_violation(plan, p[3:5])
        consistent = defect <= self.settings.defect_tol
        success = status in ACCEPTED and finite and np.isfinite(cost) and consistent and violation <= BOUND_TOL
        details = {"defect": defect, "bound_violation": violation, "ipopt_status": status}
        if status in ACCEPTED and finite and not success:
            status = "ipopt_inconsistent_plan" if not consistent else "ipopt_bounds_violated"
        max_slack = float(slack.max()) if slack.size else 0.0
        sol = NMPCSolution(X if success else sol.X, plan if success else sol.U, slack if success else sol.slack,
                           sol.lam_x, sol.lam_g)  # fmt: skip
        info = NMPCInfo(status, bool(success), elapsed, iterations, cost if success else float("nan"), X, max_slack,
                        warm, sol, details)  # fmt: skip
        return plan, info

    def bound_violation(self, U: np.ndarray, u_prev: np.ndarray) -> float:
        """Return the largest violation of the input boxes and rate bounds by inputs ``U`` (Hp, 2) after ``u_prev``."""
        s = self.settings
        v = max(float(np.max(s.u_lower - U)), float(np.max(U - s.u_upper)), 0.0)
        if s.rate_bounded:
            d = np.diff(np.vstack([np.reshape(u_prev, (1, 2)), U]), axis=0)
            v = max(v, float(np.max(s.du_lower - d)), float(np.max(d - s.du_upper)))
        return v if np.isfinite(U).all() else float("nan")

    def evaluate(self, p: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        """Return the rollout (Hp+1, 3), true cost and slacks (Hp, M) of inputs ``U`` (Hp, 2) for parameters ``p``.

        The rollout is the RK4 prediction model from the pose in ``p``; the cost is the NLP's with the
        avoidance slacks eliminated (:func:`~dmpc.controllers.nmpc.objective.true_cost_function`).
        """
        if self._rti is not None:
            return self._rti.evaluate(p, U)
        Xr, J, S = self._true(np.ascontiguousarray(U).T, p, self._weights)
        X = np.vstack([p[None, :3], np.asarray(Xr).T])
        return X, float(J), np.asarray(S).T.reshape(self.Hp, self.M)

    def _solve_rti(self, p: np.ndarray, guess: NMPCSolution, cold: bool) -> tuple[np.ndarray, NMPCInfo]:
        """Run the RTI iteration from ``guess`` (see :mod:`.rti`, :mod:`.sqp`); unsolved, fall back to IPOPT."""
        t0 = time.perf_counter()
        r = self._rti.solve(p, guess, cold)
        elapsed = time.perf_counter() - t0
        sol = NMPCSolution(r.X, r.U, r.slack)
        details = {"qp_time": r.qp_time, "qp_wall": r.qp_wall, "lin_time": r.lin_time, "qp_iterations": r.qp_iterations,
                   "step_norm": r.step_norm, "first_step_norm": r.first_step_norm, "defect": r.defect,
                   "rti_status": r.status, "rti_steps": r.steps, "compiled": self._rti.compiled,
                   "fallback": None}  # fmt: skip
        if r.success or self.settings.fallback == "none":
            max_slack = float(r.slack.max()) if r.slack.size and r.success else 0.0
            info = NMPCInfo(r.status, r.success, elapsed, r.steps, r.cost, r.X.copy(), max_slack, not cold, sol,
                            details)  # fmt: skip
            return r.U.copy(), info
        return self._fallback(p, sol if np.isfinite(r.X).all() and np.isfinite(r.U).all() else None, cold, elapsed,
                              r.steps, details)  # fmt: skip

    def _fallback(
        self, p: np.ndarray, start: NMPCSolution | None, cold: bool, elapsed: float, steps: int, details: dict[str, Any]
    ) -> tuple[np.ndarray, NMPCInfo]:
        """IPOPT from ``start`` (the best RTI point; a cold start when ``None``) after an unsolved RTI solve.

        The status says so: ``"rti_fallback_ipopt"`` (IPOPT solved it) or ``"rti_fallback_ipopt_failed"``;
        ``details`` gains ``fallback = "ipopt"``, IPOPT's status, iterations and time.
        """
        guess = start if start is not None else self.initial_guess(p[:3])
        U, ii = self._solve_ipopt(p, guess, None)
        details = {**details, "fallback": "ipopt", "ipopt_status": ii.details.get("ipopt_status", ii.status),
                   "ipopt_iterations": ii.iterations, "ipopt_time": ii.solve_time,
                   "defect": ii.details["defect"]}  # fmt: skip
        status = "rti_fallback_ipopt" if ii.success else "rti_fallback_ipopt_failed"
        info = NMPCInfo(status, ii.success, elapsed + ii.solve_time, steps + ii.iterations, ii.cost, ii.predicted,
                        ii.max_slack, not cold, ii.solution, details)  # fmt: skip
        return U, info


def _last_line(exc: BaseException) -> str:
    """Return the last non-empty line of an exception's message (CasADi's carry a call trace before it)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[-1] if lines else type(exc).__name__


def _probe(ca: Any, opts: Mapping[str, Any]) -> None:
    """Solve a one-variable NLP with ``opts`` and refuse the options if IPOPT cannot start with them.

    IPOPT refuses some settings only when it starts (a linear solver whose library is missing gives
    ``Invalid_Option``).
    """
    x = ca.SX.sym("x")
    try:
        probe = ca.nlpsol("nmpc_probe", "ipopt", {"x": x, "f": (x - 1) ** 2}, dict(opts))
        probe(x0=0.0)
        status = str(probe.stats().get("return_status", ""))
    except RuntimeError as exc:
        raise ParameterError(f"solver_options {dict(opts)!r} were refused by IPOPT: {_last_line(exc)}") from exc
    if status == "Invalid_Option":
        raise ParameterError(f"IPOPT cannot run with these solver_options (status Invalid_Option; e.g. a "
                             f"linear_solver whose library is not installed): {dict(opts)!r}")  # fmt: skip


def _plain(a: object, shape: tuple[int, ...]) -> bool:
    """Whether ``a`` is a float64 ``numpy.ndarray`` of exactly ``shape`` (no conversion needed)."""
    return type(a) is np.ndarray and a.shape == shape and a.dtype == np.float64


def _shift_rows(a: np.ndarray) -> np.ndarray:
    """Drop the first row of ``a`` and repeat the last one."""
    if a.shape[0] == 0 or a.size == 0:
        return a
    out = np.empty(a.shape)
    out[:-1] = a[1:]
    out[-1] = a[-1]
    return out
