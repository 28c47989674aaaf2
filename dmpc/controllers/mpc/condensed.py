"""Condensed per-agent MPC: prediction matrices, the QP, and its solution.

Loop invariant: ``P`` (the Hessian) and ``C`` (the constraint matrix) depend
only on the model, weights, horizons and bound *structure*; each step only
``q``, ``l`` and ``u`` are rebuilt from ``(x, u_prev, ref)``.

Decision vector ``z = [w; s]`` where ``w`` is ``dU`` (incremental form) or
``U`` (positional form), stacked step by step, and ``s >= 0`` holds one slack
per softly bounded state component (exact L1 penalty plus a small quadratic
term so that ``P`` stays positive definite).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

import solvers
from solvers.errors import QPError
from solvers.qp import check_hessian

from ...errors import ParameterError, ParameterTypeError
from ...models import LinearModel
from ...validation import FLOAT64, MAX_MAGNITUDE, as_array, as_bounds, choice, flag, positive_float, positive_int
from ..contract import AgentData, Inbox, StepInfo
from .plan import LinearPlan
from .prediction import cumulative_sum_matrix, difference_matrix, incremental_matrices, positional_matrices
from .reference import StateLift, array_reference, constant_sums
from .weights import weight_matrix
from .workspace import MPCWorkspace, SolveInfo

if TYPE_CHECKING:  # pragma: no cover
    from ...plants.linear import LinearPlant

FORMS = ("incremental", "positional")


class CondensedMPC:
    """Condensed MPC of one agent, in incremental (Delta-u) or positional form.

    A :class:`~dmpc.controllers.contract.Controller`: the team agrees on the
    model's output ``y = C x``; the agent's reference on ``y`` (thesis (3.14),
    with leader, weights and formation offsets) is lifted to a state reference
    by the steady-state map of :attr:`output_to_state` (the identity when the
    output is the state; for a double integrator with position output, the
    position reference at zero velocity).

    Parameters
    ----------
    model : LinearModel
        Agent model ``x(k+1) = A x(k) + B u(k)`` with ``n`` states, ``m`` inputs.
    Hp : int
        Prediction horizon (>= 1).
    Hu : int
        Control horizon, ``1 <= Hu <= Hp``; inputs are held after it.
    Q : None, scalar, (n,) or (n, n)
        State weight (positive semi-definite); ``None`` is the identity.
    R : None, scalar, (m,) or (m, m)
        Weight on ``du`` (incremental) or ``u`` (positional); positive
        definite; ``None`` is the identity.
    u_bounds, du_bounds : None or (lower, upper)
        Boxes on the inputs and their increments; each side a scalar or
        ``(m,)``; ``±inf`` entries are unbounded.
    x_bounds : None or (lower, upper)
        Box on the predicted states, each side scalar or ``(n,)``.
    form : {"incremental", "positional"}
        ``"incremental"``: decision ``dU`` (thesis section 3.3.3, SPEC 3);
        ``"positional"``: decision ``U`` (the thesis's comparator).
    Qf : None or (n, n), optional
        Terminal weight replacing ``Q`` at step ``Hp``.
    S : None, scalar, (m,) or (m, m), optional
        Extra penalty on the input level ``u`` in the incremental form.
    soft_state : bool, optional
        Soften ``x_bounds`` with slacks (default ``True``) so that an
        infeasible start never stops a run.
    soft_penalty : float, optional
        Linear (exact-penalty) weight of the slacks; the quadratic weight is
        ``soft_penalty * 1e-3``.
    solver_settings : dict, optional
        Default settings passed to every backend created by this controller,
        keyed by backend name, e.g. ``{"osqp": {"eps_abs": 1e-5}}``.

    Attributes
    ----------
    kind : str
        ``"linear-mpc"``.
    n, m, p : int
        State, input and shared-output sizes.
    T : float
        Sampling period of the model, seconds.
    output_to_state : numpy.ndarray, shape (n, p)
        Lifts an output reference to the state reference the cost tracks.
    Px : numpy.ndarray, shape (n*Hp, n)
    Pu : numpy.ndarray, shape (n*Hp, m)
        Effect of ``u(k-1)`` (zero in the positional form).
    Pd : numpy.ndarray, shape (n*Hp, m*Hu)
        Effect of the decision ``dU`` (or ``U`` in the positional form).
    P : numpy.ndarray, shape (nz, nz)
        Constant QP Hessian.
    C : numpy.ndarray, shape (nc, nz)
        Constant constraint matrix.
    """

    def __init__(
        self,
        model: LinearModel,
        Hp: int,
        Hu: int,
        Q: object = None,
        R: object = None,
        u_bounds: object = None,
        du_bounds: object = None,
        x_bounds: object = None,
        form: str = "incremental",
        *,
        Qf: object = None,
        S: object = None,
        soft_state: bool = True,
        soft_penalty: float = 1e4,
        solver_settings: dict[str, dict[str, Any]] | None = None,
    ):
        if not isinstance(model, LinearModel):
            raise ParameterError(f"model must be a dmpc.models.LinearModel, got {type(model).__name__}")
        choice("form", form, FORMS)
        self.model = model
        self.form = form
        self.Hp = positive_int("Hp", Hp, minimum=1)
        self.Hu = positive_int("Hu", Hu, minimum=1, maximum=self.Hp)
        n, m = model.n, model.m
        self.n, self.m = n, m
        self.Q = weight_matrix("Q", Q, n, definite=False)
        self.R = weight_matrix("R", R, m, definite=True)
        self.Qf = None if Qf is None else weight_matrix("Qf", Qf, n, definite=False)
        self.S = None if S is None else weight_matrix("S", S, m, definite=False)
        if self.S is not None and form == "positional":
            raise ParameterError("S (input-level penalty) applies to form='incremental' only; use R in 'positional'")
        self.u_bounds = as_bounds("u_bounds", u_bounds, m)
        self.du_bounds = as_bounds("du_bounds", du_bounds, m)
        self.x_bounds = as_bounds("x_bounds", x_bounds, n)
        self.soft_state = flag("soft_state", soft_state)
        self.soft_penalty = positive_float("soft_penalty", soft_penalty)
        if self.soft_penalty > MAX_MAGNITUDE:
            raise ParameterError(f"soft_penalty must be at most {MAX_MAGNITUDE:g}, got {self.soft_penalty:g}")
        self.solver_settings = _solver_settings(solver_settings)
        _check_size(model, self.Hp, self.Hu)
        self._build()
        self.p = model.p
        self.T = model.T
        self.output_is_state = model.output_is_state
        self.output_to_state = np.eye(n) if self.output_is_state else _steady_state_map(model)
        self._lift = StateLift(self.output_to_state)
        self._select = _selection(model.C)
        self._B_pinv = np.linalg.pinv(model.B)
        #: Convenience workspaces of :meth:`solve` (one-off calls); agents in a loop own theirs.
        self._workspaces: dict[str, MPCWorkspace] = {}

    # ------------------------------------------------------------------ construction
    def _build(self) -> None:
        A, B, n, m, Hp, Hu = self.model.A, self.model.B, self.n, self.m, self.Hp, self.Hu
        # Effect on X of an input held constant over the horizon (a matched constant disturbance).
        self._held_input = incremental_matrices(A, B, Hp, 1)[1]
        if self.form == "incremental":
            self.Px, self.Pu, self.Pd = incremental_matrices(A, B, Hp, Hu)
        else:
            self.Px, self.Pd = positional_matrices(A, B, Hp, Hu)
            self.Pu = np.zeros((n * Hp, m))

        Qs = [self.Q] * Hp
        if self.Qf is not None:
            Qs[-1] = self.Qf
        self.Qbar = _blkdiag(Qs)
        self.Rbar = np.kron(np.eye(Hu), self.R)
        self.n_w = m * Hu
        self._F = 2.0 * self.Pd.T @ self.Qbar  # q_w = F (Px x + Pu u_prev - Rf)
        H = 2.0 * (self.Pd.T @ self.Qbar @ self.Pd + self.Rbar)
        self._Tcum = cumulative_sum_matrix(m, Hu)
        if self.S is not None:
            Sbar = np.kron(np.eye(Hu), self.S)
            H = H + 2.0 * self._Tcum.T @ Sbar @ self._Tcum
            self._G_S = 2.0 * self._Tcum.T @ Sbar @ np.tile(np.eye(m), (Hu, 1))  # q_w += G_S u_prev
        else:
            self._G_S = None
        self._build_constraints(H)

    def _build_constraints(self, H: np.ndarray) -> None:
        n, m, Hp, Hu, nw = self.n, self.m, self.Hp, self.Hu, self.n_w
        ones_u = np.tile(np.eye(m), (Hu, 1))  # (m*Hu, m)
        # Slack structure: one slack per state component with a finite soft bound.
        lo_x = hi_x = None
        soft_dims = np.zeros(0, dtype=int)
        if self.x_bounds is not None:
            lo_x, hi_x = self.x_bounds
            if self.soft_state:
                soft_dims = np.flatnonzero(np.isfinite(lo_x) | np.isfinite(hi_x))
        ns = soft_dims.size
        self.n_slack = ns
        self.nz = nw + ns
        E = np.kron(np.ones((Hp, 1)), np.eye(n)[:, soft_dims])  # (n*Hp, ns)
        rows: list[np.ndarray] = []
        # Each block: (label, lower, upper, gain on x, gain on u_prev, gain on the disturbance estimate);
        # the bounds of a step are lower/upper - (Kx x + Ku u_prev + Kd d_hat).
        blocks: list[tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

        def add(label, Cw, Cs, lo, hi, Kx, Ku):
            keep = np.isfinite(lo) | np.isfinite(hi)
            if not np.any(keep):
                return
            rows.append(np.hstack([Cw[keep], Cs[keep]]))
            # A disturbance estimate acts like a held extra input on the predicted states only.
            Kd = self._held_input[keep] if label.startswith("x") else np.zeros((int(keep.sum()), m))
            blocks.append((label, lo[keep], hi[keep], Kx[keep], Ku[keep], Kd))

        zeros_s = np.zeros((nw, ns))
        if self.form == "incremental":
            if self.du_bounds is not None:
                lo, hi = (np.tile(b, Hu) for b in self.du_bounds)
                add("du", np.eye(nw), zeros_s, lo, hi, np.zeros((nw, n)), np.zeros((nw, m)))
            if self.u_bounds is not None:
                lo, hi = (np.tile(b, Hu) for b in self.u_bounds)
                add("u", self._Tcum, zeros_s, lo, hi, np.zeros((nw, n)), ones_u)
        else:
            if self.u_bounds is not None:
                lo, hi = (np.tile(b, Hu) for b in self.u_bounds)
                add("u", np.eye(nw), zeros_s, lo, hi, np.zeros((nw, n)), np.zeros((nw, m)))
            if self.du_bounds is not None:
                lo, hi = (np.tile(b, Hu) for b in self.du_bounds)
                first = np.zeros((nw, m))
                first[:m] = -np.eye(m)  # D U - e1 u_prev in [lo, hi]  <=>  D U in [lo + e1 u_prev, ...]
                add("du", difference_matrix(m, Hu), zeros_s, lo, hi, np.zeros((nw, n)), first)
        if self.x_bounds is not None:
            lo, hi = np.tile(lo_x, Hp), np.tile(hi_x, Hp)
            inf = np.full(n * Hp, np.inf)
            if ns == 0:
                add("x", self.Pd, np.zeros((n * Hp, 0)), lo, hi, self.Px, self.Pu)
            else:
                add("x_lower", self.Pd, E, lo, inf, self.Px, self.Pu)
                add("x_upper", self.Pd, -E, -inf, hi, self.Px, self.Pu)
                add("slack", np.zeros((ns, nw)), np.eye(ns), np.zeros(ns), np.full(ns, np.inf),
                    np.zeros((ns, n)), np.zeros((ns, m)))  # fmt: skip
        self.C = np.vstack(rows) if rows else np.zeros((0, self.nz))
        self.nc = self.C.shape[0]
        self._blocks = blocks
        self._lo_const = np.concatenate([b[1] for b in blocks]) if blocks else np.zeros(0)
        self._hi_const = np.concatenate([b[2] for b in blocks]) if blocks else np.zeros(0)
        self._Kx = np.vstack([b[3] for b in blocks]) if blocks else np.zeros((0, n))
        self._Ku = np.vstack([b[4] for b in blocks]) if blocks else np.zeros((0, m))
        self._Kd = np.vstack([b[5] for b in blocks]) if blocks else np.zeros((0, m))
        P = np.zeros((self.nz, self.nz))
        P[:nw, :nw] = H
        P[nw:, nw:] = 2.0 * 1e-3 * self.soft_penalty * np.eye(ns)
        self.P = 0.5 * (P + P.T)
        self._q_slack = np.full(ns, self.soft_penalty)
        self._plain_constants = _plain_constants(self._lo_const, self._hi_const, self._q_slack)
        self.row_labels = tuple(lbl for b in blocks for lbl in [b[0]] * b[1].size)
        try:
            check_hessian(self.P, "P (the QP Hessian built from Q, R, the model and horizons)")
        except QPError as exc:
            raise ParameterError(f"{exc} (check Q, R, S and the model's scale)") from exc
        self._build_step_maps()

    # ------------------------------------------------------------------ per-step data
    def _check_inputs(self, x: object, u_prev: object, ref: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Validate ``(x, u_prev, ref)``; return ``x``, ``u_prev`` and ``ref`` as (n,) or (Hp, n) arrays.

        The common case (right shapes, finite values) costs a few array
        checks; the detailed validators run only to word the error.
        """
        try:
            xa = np.asarray(x, dtype=float)
            ua = np.zeros(self.m) if u_prev is None else np.asarray(u_prev, dtype=float)
            ra = np.asarray(ref, dtype=float)
        except (TypeError, ValueError, OverflowError):  # not numbers: the validators word it
            xa = ua = ra = np.zeros(0)
        shapes = xa.shape == (self.n,) and ua.shape == (self.m,) and ra.shape in ((self.n,), (self.Hp, self.n))
        if shapes:
            # one range test for all three (NaN/inf fail it; so does a large value: the validators decide)
            with np.errstate(over="ignore", invalid="ignore"):
                if xa @ xa + ua @ ua + ra.reshape(-1) @ ra.reshape(-1) <= MAX_MAGNITUDE**2:
                    return xa, ua, ra
        xa = as_array("x", x, (self.n,))
        ua = np.zeros(self.m) if u_prev is None else as_array("u_prev", u_prev, (self.m,))
        ra = as_array("ref", ref, (None,) * np.ndim(np.asarray(ref, dtype=object)))
        self.reference_vector(ra)  # raises with the reason when the shape is wrong
        return xa, ua, ra

    def reference_vector(self, ref: object) -> np.ndarray:
        """Return the stacked reference ``Rf`` (n*Hp,) from ``ref`` of shape (n,) or (Hp, n)."""
        r = as_array("ref", ref, (None,) * np.ndim(np.asarray(ref, dtype=object)), finite=False)
        if r.shape == (self.n,):
            r = np.tile(r, self.Hp)
        elif r.shape == (self.Hp, self.n):
            r = r.reshape(-1)
        else:
            raise ParameterError(f"ref must have shape ({self.n},) or ({self.Hp}, {self.n}), got shape {r.shape}")
        if not np.all(np.isfinite(r)):
            raise ParameterError("ref must be finite")
        return r

    def vectors(
        self, x: np.ndarray, u_prev: np.ndarray, Rf: np.ndarray, d_hat: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(q, l, u)`` for validated ``x`` (n,), ``u_prev`` (m,), ``Rf`` (n*Hp,).

        ``d_hat`` (m,) is an estimate of a constant matched input disturbance
        (``x+ = A x + B (u + d)``); it shifts the predicted states, not the
        input bounds (offset-free tracking).
        """
        d = self._zero_m if d_hat is None else d_hat
        return self._split(self._M_traj @ np.concatenate([x, u_prev, d, Rf]))

    def step_vectors(
        self, x: np.ndarray, u_prev: np.ndarray, ref: np.ndarray, d_hat: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(q, l, u)`` for validated inputs with ``ref`` of shape (n,) or (Hp, n) (the hot path)."""
        return self._split(self._product(x, u_prev, ref, d_hat))

    def _product(self, x: np.ndarray, u_prev: np.ndarray, ref: np.ndarray, d_hat: np.ndarray | None) -> np.ndarray:
        """Return ``M [x; u_prev; d_hat; ref]`` (n_w + nc,): the head of ``q`` and the bounds' offset."""
        if ref.ndim == 1:
            M, v, vx, vu, vd, vr = self._const_parts
        else:
            M, v, vx, vu, vd, vr = self._traj_parts
            ref = ref.reshape(-1)
        vx[...] = x  # v = [x; u_prev; d_hat; ref], written through views made once
        vu[...] = u_prev
        vd[...] = 0.0 if d_hat is None else d_hat
        vr[...] = ref
        return M.dot(v)  # M.dot(v): the numbers of M @ v, with less call overhead

    def batch_vectors(
        self, x: np.ndarray, u_prev: np.ndarray, ref: np.ndarray, d_hat: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the stacked ``q`` (N, nz), ``l`` and ``u`` (N, nc) of N agents sharing this controller.

        Parameters
        ----------
        x : numpy.ndarray, shape (N, n)
        u_prev : numpy.ndarray, shape (N, m)
        ref : numpy.ndarray, shape (N, n) or (N, Hp, n)
        d_hat : numpy.ndarray, shape (N, m), optional
        """
        N = x.shape[0]
        d = np.zeros((N, self.m)) if d_hat is None else d_hat
        M = self._M_const if ref.ndim == 2 else self._M_traj
        out = np.hstack([x, u_prev, d, ref.reshape(N, -1)]) @ M.T
        q = np.empty((N, self.nz))
        q[:, : self.n_w] = out[:, : self.n_w]
        q[:, self.n_w :] = self._q_slack
        offset = out[:, self.n_w :]
        return q, self._lo_const - offset, self._hi_const - offset

    def _build_step_maps(self) -> None:
        """Stack every per-step product into one matrix: ``[q_w; offset] = M [x; u_prev; d_hat; ref]``."""
        n, m, Hp, nc = self.n, self.m, self.Hp, self.nc
        Fu = self._F @ self.Pu + (0.0 if self._G_S is None else self._G_S)
        top = [self._F @ self.Px, Fu, self._F @ self._held_input]
        bottom = [self._Kx, self._Ku, self._Kd]
        self._M_traj = np.vstack([np.hstack([*top, -self._F]), np.hstack([*bottom, np.zeros((nc, n * Hp))])])
        tile = np.kron(np.ones((Hp, 1)), np.eye(n))
        self._M_const = np.vstack([np.hstack([*top, -self._F @ tile]), np.hstack([*bottom, np.zeros((nc, n))])])
        self._zero_m = np.zeros(m)
        self._work_buffers()

    def _work_buffers(self) -> None:
        """Make the work buffers of :meth:`step_vectors`: ``(M, v, and v's views of x, u_prev, d_hat, ref)``.

        One per reference shape (constant, per step).  Views do not survive a copy or a pickle (each array
        is copied alone), so the buffers are not part of the state (:meth:`__getstate__`): made again.
        """
        n, m = self.n, self.m
        self._const_parts, self._traj_parts = (
            (M, v, v[:n], v[n : n + m], v[n + m : n + 2 * m], v[n + 2 * m :])
            for M, v in ((M, np.zeros(M.shape[1])) for M in (self._M_const, self._M_traj))
        )

    def __getstate__(self) -> dict[str, Any]:
        """Return the controller's state without the work buffers of :meth:`step_vectors` (views, made again)."""
        state = dict(self.__dict__)
        state.pop("_const_parts", None)
        state.pop("_traj_parts", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Restore the state and make the work buffers again (and what a controller saved before it kept is made)."""
        self.__dict__.update(state)
        if "_lift" not in state:
            self._lift = StateLift(self.output_to_state)
        if "_select" not in state:
            self._select = _selection(self.model.C)
        if "_plain_constants" not in state:
            self._plain_constants = _plain_constants(self._lo_const, self._hi_const, self._q_slack)
        self._work_buffers()

    def _split(self, out: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        nw = self.n_w
        if nw == self.nz:  # no slack: q is the head of this call's own product
            q = out[:nw]
        else:
            q = np.empty(self.nz)
            q[:nw] = out[:nw]
            q[nw:] = self._q_slack
        offset = out[nw:]
        return q, self._lo_const - offset, self._hi_const - offset

    def qp(self, x: object, u_prev: object, ref: object) -> solvers.QP:
        """Return the QP of one step, ``min 0.5 z'Pz + q'z s.t. l <= Cz <= u``.

        Parameters
        ----------
        x : array_like, shape (n,)
            Current state ``x(k)``.
        u_prev : array_like, shape (m,) or None
            Previously applied input ``u(k-1)`` (ignored by the positional
            cost, used by its ``du`` bounds); ``None`` means zero.
        ref : array_like, shape (n,) or (Hp, n)
            Reference, constant over the horizon or per step.

        Returns
        -------
        solvers.QP
            Dense QP; ``z[: m*Hu]`` is ``dU`` (or ``U``), the rest slacks.
        """
        x, u_prev, r = self._check_inputs(x, u_prev, ref)
        q, lo, hi = self.step_vectors(x, u_prev, r)
        return solvers.QP(self.P, q, self.C, lo, hi, name=f"{self.form}-Hp{self.Hp}-Hu{self.Hu}")

    @property
    def constrained(self) -> bool:
        """Whether the QP has any constraint row (otherwise the explicit gain solves it)."""
        return self.nc > 0

    # ------------------------------------------------------------------ solving
    def workspace(
        self,
        solver: str | None = None,
        solver_settings: Mapping[str, Any] | None = None,
        estimate_disturbance: bool = False,
        **settings: Any,
    ) -> MPCWorkspace:
        """Return a new, independent solver workspace (one per agent).

        Parameters
        ----------
        solver : str, optional
            Backend name (``solvers.available()``); ``"osqp"`` by default.
        solver_settings : mapping, optional
            Backend settings (``settings`` given as keywords are merged over them).
        estimate_disturbance : bool
            Estimate a constant matched input disturbance (see :meth:`observe`).
        """
        merged = {**dict(solver_settings or {}), **settings}
        return MPCWorkspace(self, solver, merged, estimate_disturbance)

    def solve(
        self, x: object, u_prev: object, ref: object, solver: str = "osqp", warm: bool = True
    ) -> tuple[np.ndarray, SolveInfo]:
        """Solve one step and return the plan.

        Parameters
        ----------
        x, u_prev, ref
            As in :meth:`qp`.
        solver : str
            Backend name (see ``solvers.available()``); unconstrained
            problems always use the exact precomputed gain.
        warm : bool
            Warm-start from this controller's previous solve with ``solver``.

        Returns
        -------
        plan : numpy.ndarray, shape (Hu, m)
            ``dU`` (incremental form) or ``U`` (positional form).
        info : SolveInfo
        """
        if not isinstance(solver, str):
            raise ParameterTypeError(f"solver must be a backend name (str), got {solver!r}")
        ws = self._workspaces.get(solver)
        if ws is None:
            ws = self._workspaces[solver] = self.workspace(solver)
        return ws.solve(x, u_prev, ref, warm=warm)

    def unconstrained_gain(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the first-move gains of the unconstrained problem.

        Returns
        -------
        Kx : numpy.ndarray, shape (m, n)
        Ku : numpy.ndarray, shape (m, m)
        Kr : numpy.ndarray, shape (m, n*Hp)
            With no constraints, the first element of the plan is
            ``-(Kx x + Ku u_prev) + Kr Rf``.
        """
        nw, m = self.n_w, self.m
        Pinv_F = np.linalg.solve(self.P[:nw, :nw], self._F)[:m]
        Ku = Pinv_F @ self.Pu
        if self._G_S is not None:
            Ku = Ku + np.linalg.solve(self.P[:nw, :nw], self._G_S)[:m]
        return Pinv_F @ self.Px, Ku, Pinv_F

    def predict(self, x: object, u_prev: object, plan: object) -> np.ndarray:
        """Return the predicted states ``X`` (Hp, n) for a plan (Hu, m)."""
        x = as_array("x", x, (self.n,))
        u_prev = np.zeros(self.m) if u_prev is None else as_array("u_prev", u_prev, (self.m,))
        w = as_array("plan", plan, (self.Hu, self.m)).reshape(-1)
        return (self.Px @ x + self.Pu @ u_prev + self.Pd @ w).reshape(self.Hp, self.n)

    def inputs(self, u_prev: object, plan: object) -> np.ndarray:
        """Return the planned inputs ``U`` (Hu, m) for a plan (``dU`` or ``U``)."""
        w = as_array("plan", plan, (self.Hu, self.m))
        if self.form == "positional":
            return w.copy()
        u_prev = np.zeros(self.m) if u_prev is None else as_array("u_prev", u_prev, (self.m,))
        return u_prev + np.cumsum(w, axis=0)

    def first_input(self, u_prev: np.ndarray, plan: np.ndarray) -> np.ndarray:
        """Return the input applied now: ``u_prev + dU[0]`` or ``U[0]``."""
        return plan[0].copy() if self.form == "positional" else u_prev + plan[0]

    def shifted_plan(self, plan: np.ndarray) -> np.ndarray:
        """Return the previous plan shifted by one step (the safe fallback).

        Incremental: ``[dU[1:], 0]`` (the input is held after the plan);
        positional: ``[U[1:], U[-1]]``.
        """
        out = np.empty_like(plan, dtype=float)
        out[:-1] = plan[1:]
        out[-1] = 0.0 if self.form == "incremental" else plan[-1]
        return out

    # ------------------------------------------------------------------ the Controller contract
    kind = "linear-mpc"
    exchange = "state"
    record_fields: Mapping[str, tuple[int, ...]] = {}
    avoids_collisions = False

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the states (the model's)."""
        return self.model.names

    @property
    def output_names(self) -> tuple[str, ...]:
        """Names of the shared outputs: a state's name when a row of ``C`` picks one state, else ``y_i``."""
        out = []
        for i, row in enumerate(self.model.C):
            hits = np.flatnonzero(row)
            one = hits.size == 1 and row[hits[0]] == 1.0
            out.append(self.model.names[int(hits[0])] if one else f"y_{i + 1}")
        return tuple(out)

    @property
    def input_names(self) -> tuple[str, ...]:
        """Names of the inputs, ``u_1..u_m``."""
        return tuple(f"u_{i + 1}" for i in range(self.m))

    @property
    def state_units(self) -> tuple[str, ...]:
        """Units of the states (the model's ``state_units``; empty when the model gives none)."""
        return tuple(self.model.state_units or ())

    @property
    def input_units(self) -> tuple[str, ...]:
        """Units of the inputs (the model's ``input_units``; empty when the model gives none)."""
        return tuple(self.model.input_units or ())

    @property
    def output_units(self) -> tuple[str, ...]:
        """Units of the shared outputs: a state's unit when a row of ``C`` picks one state, else ``""``."""
        units = self.state_units
        if not units:
            return ()
        out = []
        for row in self.model.C:
            hits = np.flatnonzero(row)
            out.append(units[int(hits[0])] if hits.size == 1 and row[hits[0]] == 1.0 else "")
        return tuple(out)

    @property
    def output_by_rows(self) -> bool:
        """Whether :meth:`output` of stacked states (..., n) is, row for row, its output of each state.

        True when ``C`` picks states (every row one entry 1 among zeros: the outputs are copies) or the output
        is the state; a general ``C`` is a matrix product, whose rounding may depend on the stack.
        """
        return self.output_is_state or self._select is not None

    def output(self, x: np.ndarray) -> np.ndarray:
        """Return ``y = C x`` for ``x`` (n,) or stacked (..., n)."""
        if self.output_is_state:
            return x
        select = self._select
        if type(x) is np.ndarray and x.dtype is FLOAT64 and x.ndim and x.shape[-1] == self.n:
            if select is not None:  # C picks states: y = x[select] (a copy), the same for one state or a stack
                return x[select] if x.ndim == 1 else x[..., select]
            if x.ndim == 1:  # one state: C.dot(x), the same numbers as x @ C.T
                return self.model.C.dot(x)
        return x @ self.model.C.T

    def plan_from(self, x: np.ndarray, u_prev: np.ndarray, decision: np.ndarray) -> LinearPlan:
        """Wrap a decision ``w`` (Hu, m) taken from ``(x, u_prev)`` as a plan."""
        return LinearPlan(self, x, u_prev, decision)

    def plan(self, x: np.ndarray, u_prev: np.ndarray, decision: np.ndarray) -> LinearPlan:
        """Wrap a decision as :meth:`plan_from` does (deprecated spelling: it read like :meth:`plant`)."""
        import warnings

        warnings.warn("CondensedMPC.plan() is deprecated: use CondensedMPC.plan_from() (the same arguments)",
                      DeprecationWarning, stacklevel=2)  # fmt: skip
        return self.plan_from(x, u_prev, decision)

    def reference(self, agent: AgentData, inbox: Inbox) -> np.ndarray:
        """Return the state reference (n,) or (Hp, n) of this step: (3.14) on the outputs, lifted to the states."""
        sums = constant_sums(self, agent, inbox, divided=True)  # the common case, on Python floats
        if sums is not None:
            r = sums[0]
            return np.array(r if self.output_is_state else self._lift.of_list(r), dtype=float)
        ref = array_reference(self, agent, inbox)
        return ref if self.output_is_state else self._lift(ref)

    def decide(self, agent: AgentData, reference: np.ndarray) -> tuple[LinearPlan | None, StepInfo]:
        """Solve this step's QP with the agent's workspace."""
        ws: MPCWorkspace = agent.workspace
        d_hat = ws.d_hat if ws.estimate_disturbance else self._zero_m  # ws.disturbance_estimate
        out = self._product(agent.x, agent.u_prev, reference, d_hat)
        q, lo, hi = self._split(out)
        # |out| below 1e150 proves the vectors usable (see _plain_constants): one test instead of three, on Python
        # floats (no floating-point flags: hypot does not overflow, and a NaN or an infinity fails it)
        usable = self._plain_constants and math.hypot(*out.tolist()) < _PROVEN
        decision, info = ws.solve_vectors(q, lo, hi, usable=usable)
        plan = LinearPlan(self, agent.x, agent.u_prev, decision) if info.success else None
        return plan, StepInfo(info.status, info.success, info.solve_time, info.iterations, {}, info)

    def fallback(self, agent: AgentData) -> LinearPlan:
        """Return the previous plan shifted by one step, or the held input when there is none.

        Incremental: the previous ``dU`` shifted (its next increment, then 0);
        positional: its next input, then the last one held.
        """
        if agent.plan is not None:
            return agent.plan
        hold = np.zeros((self.Hu, self.m)) if self.form == "incremental" else np.tile(agent.u_prev, (self.Hu, 1))
        return LinearPlan(self, agent.x, agent.u_prev, hold)

    def observe(self, agent: AgentData, u: np.ndarray, x_next: np.ndarray) -> None:
        """With ``estimate_disturbance``: ``d_hat = B^+ (x(k+1) - A x(k) - B u(k))``, held over the prediction."""
        ws: MPCWorkspace = agent.workspace
        if ws.estimate_disturbance:
            ws.d_hat = self._B_pinv @ (x_next - self.model.step(agent.x, u))

    def message_extras(self, agent: AgentData) -> dict[str, np.ndarray]:
        """Nothing besides the state (and the plan when exchanging plans)."""
        return {}

    def plant(self) -> LinearPlant:
        """Return the prediction model as the agent's plant."""
        from ...plants.linear import LinearPlant

        return LinearPlant(self.model)

    def describe(self) -> dict[str, Any]:
        """Return every parameter as a JSON-able dict (run metadata; :func:`dmpc.controllers.build` inverts it)."""

        def box(b):
            return None if b is None else [b[0].tolist(), b[1].tolist()]

        return {
            "type": "CondensedMPC", "form": self.form, "Hp": self.Hp, "Hu": self.Hu, "model": self.model.describe(),
            "Q": self.Q.tolist(), "R": self.R.tolist(), "Qf": None if self.Qf is None else self.Qf.tolist(),
            "S": None if self.S is None else self.S.tolist(), "u_bounds": box(self.u_bounds),
            "du_bounds": box(self.du_bounds), "x_bounds": box(self.x_bounds), "soft_state": self.soft_state,
            "soft_penalty": self.soft_penalty, "solver_settings": self.solver_settings, "nz": self.nz, "nc": self.nc,
        }  # fmt: skip

    def __repr__(self) -> str:
        return (
            f"CondensedMPC(form={self.form!r}, n={self.n}, m={self.m}, Hp={self.Hp}, Hu={self.Hu}, "
            f"nz={self.nz}, nc={self.nc})"
        )


#: Bound on the norm of ``out`` (the product of :meth:`CondensedMPC._product`) below which the QP vectors
#: are usable without testing them (with :func:`_plain_constants`).
_PROVEN = 1e150


def _plain_constants(lo: np.ndarray, hi: np.ndarray, q_slack: np.ndarray) -> bool:
    """Whether a product ``out`` of norm below 1e150 proves the QP vectors usable (:func:`usable_qp_vectors`).

    Every entry of ``out`` is then finite and below 1e150 in magnitude, so ``q = [out[:n_w]; q_slack]`` is finite
    with ``q . q`` far from overflowing, and ``l = lo - out[n_w:]``, ``u = hi - out[n_w:]`` are finite or
    open (``-inf`` below, ``+inf`` above) with finite sums: the checks of :meth:`MPCWorkspace.solve_vectors`
    pass.  That holds when no constant lower bound is ``+inf`` or NaN, no upper bound ``-inf`` or NaN, the
    finite ones are at most 1e200 in magnitude and the slack costs are finite, at most 1e100.

    Parameters
    ----------
    lo, hi : numpy.ndarray, shape (nc,)
        The constant parts of the bounds.
    q_slack : numpy.ndarray, shape (n_slack,)
        The slack costs.
    """
    with np.errstate(invalid="ignore"):
        lo_ok = not np.any(np.isnan(lo) | (lo == np.inf) | (np.isfinite(lo) & (np.abs(lo) > 1e200)))
        hi_ok = not np.any(np.isnan(hi) | (hi == -np.inf) | (np.isfinite(hi) & (np.abs(hi) > 1e200)))
    slack_ok = bool(np.all(np.isfinite(q_slack)) and np.all(np.abs(q_slack) <= 1e100))
    return bool(lo_ok and hi_ok and slack_ok)


def _selection(C: np.ndarray) -> np.ndarray | None:
    """Return the state each output picks (p,) when every row of ``C`` (p, n) is one entry 1 among zeros, else ``None``.

    Then ``C x`` is ``x[selection]``: a product by 1 and sums with products by 0 are exact for a finite state
    (only the sign of a zero output may differ), and a state that is not finite is refused by the loop
    whatever its output.
    """
    picks = []
    for row in np.asarray(C, dtype=float):
        hits = np.flatnonzero(row)
        if hits.size != 1 or row[hits[0]] != 1.0:
            return None
        picks.append(int(hits[0]))
    out = np.array(picks, dtype=np.intp)
    out.setflags(write=False)
    return out


def _solver_settings(value: object) -> dict[str, dict[str, Any]]:
    """Validate ``solver_settings``: a mapping of backend name to a mapping of its settings."""
    if value is None:
        return {}
    if not isinstance(value, Mapping) or not all(isinstance(k, str) and isinstance(v, Mapping)
                                                 for k, v in value.items()):  # fmt: skip
        raise ParameterTypeError("solver_settings must map backend names to mappings of their settings "
                                 f"(e.g. {{'osqp': {{'eps_abs': 1e-6}}}}), got {value!r}")  # fmt: skip
    return {k: dict(v) for k, v in value.items()}


#: Largest condensed prediction matrix (entries) a CondensedMPC builds: 2**27 float64 entries (1 GiB).
MAX_ENTRIES = 1 << 27


def _check_size(model: LinearModel, Hp: int, Hu: int) -> None:
    """Refuse horizons whose condensed matrices would not fit in memory (1 GiB per matrix).

    The largest are square in the stacked prediction (``Qbar``, (n Hp, n Hp)) and in the decision.
    """
    entries = (model.n * Hp + model.m * Hu) ** 2
    if entries > MAX_ENTRIES:
        raise ParameterError(f"Hp = {Hp}, Hu = {Hu} with n = {model.n}, m = {model.m}: the condensed prediction "
                             f"matrices would hold {entries:.3g} entries each (at most {MAX_ENTRIES:.3g})")  # fmt: skip


def _steady_state_map(model: LinearModel) -> np.ndarray:
    """Map ``Gamma`` (n, p) from an output reference ``r`` to the steady state ``x_s`` with ``C x_s = r``.

    ``x_s`` solves ``[[A - I, B], [C, 0]] [x_s; u_s] = [0; r]`` (minimum norm);
    a model for which some output cannot be held at rest is refused.
    """
    n, m, p = model.n, model.m, model.p
    M = np.block([[model.A - np.eye(n), model.B], [model.C, np.zeros((p, m))]])
    G = np.linalg.pinv(M)[:, n:]
    rhs = np.vstack([np.zeros((n, p)), np.eye(p)])
    if not np.allclose(M @ G, rhs, atol=1e-9):
        raise ParameterError("the model cannot hold every output y = C x at rest (no steady state): choose C "
                             "(e.g. positions) so that every output reference has an equilibrium")  # fmt: skip
    return G[:n]


def _blkdiag(mats: list[np.ndarray]) -> np.ndarray:
    import scipy.linalg

    return scipy.linalg.block_diag(*mats)
