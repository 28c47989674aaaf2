"""Team real-time iteration: the RTI steps of many unicycles sharing one controller, in one call per step.

:class:`TeamRTI` runs, for ``N`` agents sharing one
:class:`~dmpc.controllers.nmpc.UnicycleNMPC` with ``method="rti"``, the
Gauss-Newton step of :mod:`~dmpc.controllers.nmpc.rti` for all of them at
once:

1. **linearisation**: the per-agent function of the RTI mode
   (:class:`~dmpc.controllers.nmpc.rti.RTISolver`'s: the RK4 stage Jacobians
   mapped over the ``Hp`` stages plus the condensing recursion, giving the
   condensed prediction ``G`` (3 Hp, 2 Hp + 1) of each agent; compiled when a
   C compiler is found, interpreted otherwise) is mapped once more over the
   agents (``Function.map(N, "serial")``) and called once through CasADi's
   buffer interface;
2. **QP building**: the condensed Hessians ``2 (G' W G + W_u)`` (N, 2 Hp, 2 Hp),
   gradients (N, 2 Hp) and bounds (N, m) of all agents over the agent axis (no Python
   loop per agent); with diagonal weights (the default) each Hessian is
   ``X X' + 2 W_u``, ``X = G' diag(sqrt(2 w))``, one symmetric product per agent
   (BLAS), symmetric to the last bit, and ``X``, the gradients, the bounds and the
   update of the iterates are compiled passes (:mod:`~dmpc.controllers.nmpc.team_qp`;
   batched numpy products with dense weights or without numba);
3. **solve**: the N QPs in one call of the batch kernel
   ``solvers.kernel.solve_batch`` (the input boxes and the rate rows form one
   constraint matrix shared by the team), warm-started from each agent's
   previous working set, shifted by one stage.

In the team loop (:meth:`TeamRTI.decide`) the references, shifts and feedforward of the agents
are computed for the team too (each distinct message read once, sums over the edges).

Every agent's result is the one ``UnicycleNMPC.solve`` (RTI) computes for that
agent alone, up to rounding (the QPs are strictly convex, so their solutions are
unique): the same iteration (:func:`~dmpc.controllers.nmpc.sqp.iterate`, for the
agents still iterating only), the same status rule (step norm and dynamics defect
within the tolerances, the plan's states and cost those of its rollout, evaluated
by the same true-cost function mapped over the agents) and the same fallback: a
member the iteration does not solve is solved by the controller's IPOPT from its
best iterate, and says so (``"rti_fallback_ipopt"``).

Avoidance constraints (``collision_radius``) are not supported by the team step
(:class:`~dmpc.errors.ParameterError`): they need per-agent constraint matrices
padded to the neighbour slots and the restarts of the team mode.

A member whose data are not finite (pose, reference, previous input) is
reported failed (``"rti_nonfinite"``) and left out of the solver call; a member
whose warm start is not finite or whose QP fails goes to the fallback like one
that does not converge (``"rti_qp_<status>"`` / ``"rti_nonfinite"`` with
``dmpc.fallback = "none"``); the others are unaffected.  In the team loop
(:class:`~dmpc.strategies.Batched`) each failed member applies its own fallback.

Formerly ``dmpc.controllers.nmpc.fleet.FleetRTI`` and ``FleetStep`` (in dmpc, "fleet" names the team run
as separate processes, :mod:`dmpc.runtime`, alone); the old names keep working for one release, with a
:class:`DeprecationWarning`.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field
from itertools import chain
from operator import is_, itemgetter
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ...errors import DimensionError, ParameterError, ParameterTypeError
from ...frozen import maker
from ...messages import predicted_states
from ...plants.kinematics import rk4_step, rollouts
from ...validation import as_array
from ..contract import Decision, StepInfo, settle
from . import team_qp
from .rti import RTISolver
from .solution import NMPCInfo, NMPCSolution
from .sqp import Linearised, iterate
from .team import POSE_KINDS, NMPCPlan, NMPCReference, PlanBatch, _poses, _positions, stacked_states

if TYPE_CHECKING:  # pragma: no cover
    from ..contract import AgentData, Inbox
    from .controller import UnicycleNMPC

__all__ = ["TeamRTI", "TeamRTIStep", "kernel_solver"]

#: Kernel statuses -> statuses of the RTI mode (``"rti_qp_<status>"``).
_SOLVED = "solved"


#: Mapped functions kept per team step (the team's size, and the powers of two below it: see _map_size).
_MAPS_KEPT = 12


def _map_size(n: int, cached: dict[int, Any]) -> int:
    """Return the size of the map that evaluates ``n`` members (``cached``: the maps made, by size).

    ``n`` itself when made (or when no larger map is: a team's first call); else the smallest map made that
    is at most twice ``n``, or the next power of two from ``n`` (a sweep of the few members still
    iterating pads at most to twice its size, with a few maps made once).
    """
    if n in cached:
        return n
    larger = [k for k in cached if k > n]
    if not larger:
        return n
    near = min(larger)
    return near if near <= 2 * n else 1 << (n - 1).bit_length()


def _add_diagonals(H: np.ndarray, diagonals: list[tuple[int, np.ndarray]] | None, dense: np.ndarray) -> None:
    """``H += dense`` for a C-contiguous stack ``H`` (k, n, n), adding only ``dense``'s nonzero ``diagonals``.

    ``diagonals`` holds ``(offset, values)`` of every diagonal of ``dense`` with a nonzero entry (``None``: add
    ``dense`` whole); an entry off them would gain exactly ``0.0`` (the same number, a zero's sign aside).
    """
    if diagonals is None or not H.flags.c_contiguous:
        H += dense
        return
    n = H.shape[-1]
    flat = H.reshape(H.shape[0], n * n)  # a view (H is contiguous)
    for offset, values in diagonals:
        start = offset if offset >= 0 else -offset * n
        flat[:, start : start + values.size * (n + 1) : n + 1] += values


class _TeamProblem:
    """The team's members as :func:`~dmpc.controllers.nmpc.sqp.iterate` sees them (batch index -> member)."""

    def __init__(self, team, members, x, up, fu0, b, Wc, ref, ur, own, cw, P, working, timing) -> None:  # type: ignore[no-untyped-def]
        self.team, self.members = team, members
        self.x, self.up, self.fu0, self.b, self.Wc = x, up, fu0, b, Wc
        self.ref, self.ur, self.own, self.cw, self.P = ref, ur, own, cw, P
        self.working, self.timing = working, timing

    def step(self, idx: np.ndarray, X: np.ndarray, U: np.ndarray, S: np.ndarray) -> Linearised:
        fl, rows = self.team, self.members[idx]
        ok, status, Xl, Un, norm, its = fl._step(rows, self.x, self.up, self.fu0, self.b, self.Wc, X, U,
                                                 self.working, self.timing)  # fmt: skip
        if fl._compiled_cost:  # diagonal weights: one compiled pass, the members' rows read by index
            model = np.full(idx.size, np.nan)
            got = np.flatnonzero(ok)
            if got.size:
                J = np.empty(got.size)
                Xg, Ug = (Xl, Un) if got.size == ok.size else (Xl[got], Un[got])
                team_qp.model_costs(Xg, Ug, self.ref, self.ur, self.up, self.own, self.cw, rows[got],
                                    fl.rti._wd, fl.rti._rd, fl.rti._sd, J)  # fmt: skip
                model[got] = J
        elif ok.all() and rows.size == self.x.shape[0]:  # every member, every QP solved: no selection to copy
            model = fl._cost(Xl, Un, self.ref, self.ur, self.up, self.own, self.cw)
        else:
            model = np.full(idx.size, np.nan)
            if ok.any():
                r = rows[ok]
                model[ok] = fl._cost(Xl[ok], Un[ok], self.ref[r], self.ur[r], self.up[r], self.own[r], self.cw[r])
        return Linearised(ok, status, Xl, Un, norm, model, its)

    def evaluate(self, idx: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t0 = time.perf_counter()
        rows = self.members[idx]
        every = rows.size == self.P.shape[0]  # every member, in order: no selection to copy
        X, J = self.team._evaluate(self.P if every else self.P[rows], U, self.x if every else self.x[rows])
        self.timing["eval"] += time.perf_counter() - t0
        return X, J, np.zeros((idx.size, self.team.Hp, 0))

    def feasible(self, idx: np.ndarray, U: np.ndarray) -> np.ndarray:
        team = self.team
        if not team_qp.AVAILABLE:
            return team.rti.feasible(U, self.up[self.members[idx]])
        ok = np.empty(idx.size, dtype=bool)
        team_qp.feasible_inputs(np.ascontiguousarray(U), self.up, self.members[idx], *team._u_bounds,
                                *team._du_bounds, team.rti._n_rate > 0, 1e-9, ok)  # fmt: skip
        return ok


_new = object.__new__
_set = object.__setattr__
_reference = maker(NMPCReference)


def _solution(X: np.ndarray, U: np.ndarray, slack: np.ndarray) -> NMPCSolution:
    """``NMPCSolution(X, U, slack)``, its fields set at once (its frozen ``__init__`` sets them one by one)."""
    sol = _new(NMPCSolution)
    _set(sol, "__dict__", {"X": X, "U": U, "slack": slack, "lam_x": None, "lam_g": None})
    return sol


def _info(
    status: str, success: bool, solve_time: float, iterations: int, cost: float, predicted: np.ndarray,
    max_slack: float, warm: bool, solution: NMPCSolution, details: dict[str, Any],
) -> NMPCInfo:  # fmt: skip
    """``NMPCInfo(...)`` of the same arguments, its fields set at once (as :func:`_solution`)."""
    info = _new(NMPCInfo)
    _set(info, "__dict__", {"status": status, "success": success, "solve_time": solve_time, "iterations": iterations,
                            "cost": cost, "predicted": predicted, "max_slack": max_slack, "warm": warm,
                            "solution": solution, "details": details})  # fmt: skip
    return info


def kernel_solver(kernel: str = "auto") -> tuple[Any, str]:
    """Return ``(solve, name)``: :func:`solvers.kernel.solve_batch` on the compiled kernel, or on its DAQP loop.

    ``kernel="auto"``: the compiled kernel when numba is available, the DAQP loop otherwise;
    ``"daqp-loop"``: the loop (one ``daqp.solve`` per agent).
    """
    from solvers.kernel import AVAILABLE, solve_batch

    if kernel not in ("auto", "daqp-loop"):
        raise ParameterError(f"kernel must be 'auto' or 'daqp-loop', got {kernel!r}")
    if kernel == "daqp-loop" or not AVAILABLE:
        return functools.partial(solve_batch, engine="daqp-loop"), "daqp loop (one daqp.solve per agent)"
    return functools.partial(solve_batch, engine="numba"), "solvers.kernel.solve_batch"


@dataclass(frozen=True)
class TeamRTIStep:
    """Outcome of one :meth:`TeamRTI.solve` for N agents.

    Attributes
    ----------
    X : numpy.ndarray, shape (N, Hp+1, 3)
        New state iterates (the linearisation point for failed members).
    U : numpy.ndarray, shape (N, Hp, 2)
        New inputs (the linearisation point for failed members).
    status : list of str
        Per agent, the status of the per-agent mode: ``"rti_solved"``, ``"rti_fallback_ipopt"``,
        ``"rti_fallback_ipopt_failed"``, or (fallback ``"none"``, or data not finite) ``"rti_max_iter"``,
        ``"rti_line_search_failed"``, ``"rti_qp_<kernel status>"``, ``"rti_nonfinite"``.
    success : numpy.ndarray of bool, shape (N,)
    steps : numpy.ndarray of int, shape (N,)
        Gauss-Newton steps taken (1 when warm-started).
    qp_iterations : numpy.ndarray of int, shape (N,)
        Kernel iterations, summed over the steps.
    step_norm : numpy.ndarray, shape (N,)
        Inf-norm of each agent's last input step (NaN when failed).
    cost : numpy.ndarray, shape (N,)
        True cost of each plan (the NLP cost of the rollout of its inputs; NaN when failed).
    timing : dict of str to float
        Wall seconds of the whole call: ``lin`` (argument filling + the one CasADi call, per
        Gauss-Newton step, summed), ``build`` (batched QP assembly and the update of the iterates),
        ``kernel`` (the kernel calls), ``eval`` (rollouts and true costs of the iterates),
        ``fallback`` (IPOPT solves of members the iteration did not solve), ``total``; and ``sweeps``
        (Gauss-Newton sweeps over the team).
    details : list of dict
        Per member, what ``NMPCInfo.details`` of the per-agent mode holds: ``step_norm``,
        ``first_step_norm``, ``defect``, ``rti_status``, ``rti_steps``, ``fallback`` (and IPOPT's status,
        iterations and time for a member that fell back).
    infos : dict of int to NMPCInfo
        The IPOPT results of the members that fell back (by index).
    """

    X: np.ndarray
    U: np.ndarray
    status: list[str]
    success: np.ndarray
    steps: np.ndarray
    qp_iterations: np.ndarray
    step_norm: np.ndarray
    cost: np.ndarray
    timing: dict[str, float]
    details: list[dict[str, Any]] = field(default_factory=list)
    infos: dict[int, Any] = field(default_factory=dict)


class TeamRTI:
    """The RTI step of N unicycles sharing one ``UnicycleNMPC(method="rti")``, in one call.

    Parameters
    ----------
    controller : UnicycleNMPC
        The shared controller (``method="rti"``, no ``collision_radius``).
    compile : bool or "auto"
        Code-generate and compile the per-agent linearisation function (``"auto"``: when a
        C compiler is found; checked against the interpreted function once).
    cache : pathlib.Path, optional
        Cache directory of the compiled function (default :func:`~dmpc.controllers.nmpc.rti.cache_dir`).
    parallel : {"serial", "thread"}
        CasADi map evaluation over the agents (``"thread"`` uses CasADi's thread pool).
    kernel : {"auto", "daqp-loop"}
        QP solver of the team step: ``solvers.kernel.solve_batch`` (``"auto"``, when importable) or one
        ``daqp.solve`` per agent (``"daqp-loop"``, the reference; also the fallback without the kernel).

    Raises
    ------
    ParameterError
        Not a ``UnicycleNMPC`` with ``method="rti"``, or avoidance constraints are enabled.
    """

    def __init__(
        self, controller: UnicycleNMPC, compile: bool | str = "auto", cache: Path | None = None,
        parallel: str = "serial", kernel: str = "auto",
    ) -> None:  # fmt: skip

        # the controller's kind, not its class: the controller module builds this step (``batch_decider``)
        method = getattr(getattr(controller, "settings", None), "method", None)
        if getattr(controller, "kind", None) != "unicycle-nmpc" or method != "rti":
            raise ParameterError("TeamRTI needs a UnicycleNMPC with method='rti'")
        if controller.M:
            raise ParameterError(
                "the team RTI step does not support avoidance constraints: build the UnicycleNMPC without "
                "collision_radius, or run the team per agent (strategy='per-agent')"
            )
        if parallel not in ("serial", "thread"):
            raise ParameterError(f"parallel must be 'serial' or 'thread', got {parallel!r}")
        self.ctrl = controller
        s = self.settings = controller.settings
        self.Hp = s.Hp
        self.nU = 2 * s.Hp
        self.single = s.shooting == "single"
        self.parallel = parallel
        # The RTI machinery of one agent without avoidance slots (M = 0): its linearisation function
        # (stage (Xb_k, Ub_k, Xb_{k+1}) mapped over the horizon plus the condensing recursion: lin (18, Hp),
        # G (3 Hp, nU + 1)), compiled or interpreted, and the QP's constant matrices; mapped over the agents here.
        self.rti = RTISolver(s, 0, compile=compile, cache=cache)
        self.interpreted = self.rti.interpreted
        self.agent_function = self.rti.linearize
        self.compiled = self.rti.compiled
        self._maps: dict[int, tuple[Any, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._evals: dict[int, tuple[Any, ...]] = {}
        self.solve_batch, self.kernel = kernel_solver(kernel)
        self._constants()
        #: Working sets of the last kernel call per agent key (warm start of the next call, shifted).
        self._working: dict[Hashable, np.ndarray] = {}
        #: Timing of the last :meth:`decide` (s): ``prepare``, ``lin``, ``build``, ``kernel``, ``finish``, ``total``.
        self.last_timing: dict[str, float] = {}
        #: ``(solutions, X, U)``: the last call's solutions when every member's is a row of its X (K, Hp+1, 3) and
        #: U (K, Hp, 2) (the next call's warm starts shift those arrays); ``None`` otherwise.
        self._solutions: tuple[list[NMPCSolution], np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ set-up
    def _constants(self) -> None:
        """Set the matrices that do not change: the RTI mode's (from :class:`RTISolver`) and the team's."""
        s, Hp, nU, rti = self.settings, self.Hp, self.nU, self.rti
        self.Wfull, self.D, self.Rt, self.St, self.Wu, self.cmask = rti.Wfull, rti.D, rti.Rt, rti.St, rti.Wu, rti.cmask
        self.rate_rows, self.du_lo, self.du_hi, self.u_lo, self.u_hi = (rti.rate_rows, rti.du_lo, rti.du_hi, rti.u_lo,
                                                                        rti.u_hi)  # fmt: skip
        D = self.D
        # 2 W_u, symmetric to the last bit (so is the condensed Hessian 2 (G' W G + W_u) built from it).
        self._Wu2 = self.Wu + self.Wu.T
        # Its nonzero diagonals (offset, values): W_u is banded (the input weights and the rate coupling of
        # consecutive stages), so adding it to the team's Hessians touches those entries only (every other entry
        # of 2 W_u is zero); a dense 2 W_u is added whole.
        offsets = [o for o in range(1 - nU, nU) if np.diagonal(self._Wu2, o).any()]
        self._Wu2_diagonals = [(o, np.diagonal(self._Wu2, o).copy()) for o in offsets] if len(offsets) <= 7 else None
        # The sparse constants of the compiled QP passes (team_qp): W_u' (the gradient's U W_u), D's rate rows
        # and 2 W_u in CSR form; the input bounds per stage.
        self._WuT_csr = team_qp.csr(self.Wu.T)
        self._Drate_csr = team_qp.csr(D[self.rate_rows])
        self._Wu2_csr = team_qp.csr(self._Wu2)
        self._u_bounds = (np.asarray(s.u_lower, dtype=float).reshape(2).copy(),
                          np.asarray(s.u_upper, dtype=float).reshape(2).copy())  # fmt: skip
        self._du_bounds = (np.asarray(s.du_lower, dtype=float).reshape(2).copy(),
                           np.asarray(s.du_upper, dtype=float).reshape(2).copy())  # fmt: skip
        self._ranges: dict[int, np.ndarray] = {}
        #: Whether the model costs take the compiled pass (diagonal weights, numba available).
        self._compiled_cost = team_qp.AVAILABLE and all(
            v is not None for v in (self.rti._wd, self.rti._rd, self.rti._sd)
        )
        #: The constraint matrix shared by the team: input boxes (identity) then the rate rows, (m, nU).
        self.A = np.vstack([np.eye(nU), D[self.rate_rows]])
        self.m = self.A.shape[0]
        # Row shift of a working set by one stage: rows of each block are stage-major.
        per_stage_rate = int(np.count_nonzero(np.isfinite(s.du_lower) | np.isfinite(s.du_upper)))
        idx = []
        for start, per in ((0, 2), (nU, per_stage_rate)):
            size = per * Hp
            rows = np.arange(start, start + size)
            if size:
                rows = np.concatenate([rows[per:], rows[size - per :]])
            idx.append(rows)
        self._shift_rows = np.concatenate(idx).astype(int)

    def _arange(self, n: int) -> np.ndarray:
        """``np.arange(n)`` (int64), made once per size (read-only)."""
        got = self._ranges.get(n)
        if got is None:
            if len(self._ranges) >= _MAPS_KEPT:
                self._ranges.clear()
            got = self._ranges[n] = np.arange(n, dtype=np.int64)
            got.setflags(write=False)
        return got

    def _mapped(self, n: int) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return the linearisation mapped over at least ``n`` agents with its bound arrays (cached per size).

        A size seen before is reused exactly; a smaller one (the members still iterating after the team's
        sweep, or a cold start) reuses a cached map at most twice as large (the caller pads the extra rows), or
        gets one of the next power of two (:func:`_map_size`): a sweep of a few members evaluates a few rows,
        not the team's, and the maps stay few.
        """
        got = self._maps.get(n)
        if got is None:
            n = _map_size(n, self._maps)
            got = self._maps.get(n)
        if got is None:
            Hp, nU = self.Hp, self.nU
            fun = self.agent_function.map(n, self.parallel)
            # numpy (a, b) in C order is the column-major (b, a) layout of CasADi.
            inp = np.zeros((n, Hp, 8))
            dx0 = np.zeros((n, 3))
            lin = np.zeros((n, Hp, self.rti.n_out))  # the stage linearisations (not used: G holds them condensed)
            Gt = np.zeros((n, nU + 1, 3 * Hp))  # G transposed per agent
            buf, ev = fun.buffer()
            buf.set_arg(0, memoryview(inp.reshape(-1)))
            buf.set_arg(1, memoryview(dx0.reshape(-1)))
            buf.set_res(0, memoryview(lin.reshape(-1)))
            buf.set_res(1, memoryview(Gt.reshape(-1)))
            # scratch of the QP building: X = G' diag(sqrt(2 w)) (with the row of c: Gt's layout, see _step) and the
            # Hessians (reused: no fresh pages per call)
            got = ((buf, ev, lin), inp, dx0, Gt, np.empty((n, nU + 1, 3 * Hp)), np.empty((n, nU, nU)))
            if len(self._maps) >= _MAPS_KEPT:  # many different team sizes: keep the cache small
                self._maps.clear()
            self._maps[n] = got
        return got

    def describe(self) -> dict[str, Any]:
        """JSON-able description: what the team step runs."""
        return {"type": "TeamRTI", "linearisation": "casadi map over agents (" + self.parallel + ")",
                "compiled": self.compiled, "kernel": self.kernel, "Hp": self.Hp,
                "shooting": self.settings.shooting}  # fmt: skip

    # ------------------------------------------------------------------ one team call
    def solve(
        self,
        x: np.ndarray,
        reference: np.ndarray,
        u_prev: np.ndarray | None = None,
        u_ref: np.ndarray | None = None,
        warm_start: Sequence[NMPCSolution | None] | None = None,
        own_plan: np.ndarray | None = None,
        consistency: np.ndarray | float = 0.0,
        keys: Sequence[Hashable] | None = None,
    ) -> TeamRTIStep:
        """Run the RTI step of N agents: what ``UnicycleNMPC.solve`` (RTI) returns for each, in one call.

        Parameters
        ----------
        x : numpy.ndarray, shape (N, 3)
            Measured poses.
        reference : numpy.ndarray, shape (N, Hp, 3)
            Reference poses of every agent.
        u_prev : numpy.ndarray, shape (N, 2), optional
            Previous inputs (zero by default).
        u_ref : numpy.ndarray, shape (N, Hp, 2), optional
            Input references (zero by default).
        warm_start : sequence of N NMPCSolution or None, optional
            Linearisation points (``None``: a cold start for that agent, iterated to convergence).
        own_plan : numpy.ndarray, shape (N, Hp, 2), optional
            Broadcast positions of the consistency term (used where ``consistency > 0``).
        consistency : float or numpy.ndarray, shape (N,)
            Consistency weights (0 disables the term for that agent).
        keys : sequence of N hashables, optional
            Agent identities: the kernel's working set of each is kept and, shifted by one stage,
            warm-starts its next call (none kept without keys).

        Returns
        -------
        TeamRTIStep
        """
        t_start = time.perf_counter()
        Hp = self.Hp
        # Shapes are checked; non-finite values are not refused here (those members fail alone, below).
        x = as_array("x", x, (None, 3), finite=False)
        N = x.shape[0]
        ref = as_array("reference", reference, (N, Hp, 3), finite=False)
        up = np.zeros((N, 2)) if u_prev is None else as_array("u_prev", u_prev, (N, 2), finite=False)
        ur = np.zeros((N, Hp, 2)) if u_ref is None else as_array("u_ref", u_ref, (N, Hp, 2), finite=False)
        if np.ndim(consistency) == 0:
            cw = np.full(N, float(consistency))  # type: ignore[arg-type]
        else:
            cw = as_array("consistency", consistency, (N,), finite=False).copy()
        own = np.zeros((N, Hp, 2)) if own_plan is None else as_array("own_plan", own_plan, (N, Hp, 2), finite=False)
        if own_plan is None:
            cw[:] = 0.0
        warm = [None] * N if warm_start is None else list(warm_start)
        if len(warm) != N:
            raise DimensionError(f"warm_start must hold {N} entries (one per agent), got {len(warm)}")
        for i, w in enumerate(warm):
            if w is not None and not isinstance(w, NMPCSolution):
                raise ParameterTypeError(f"warm_start[{i}] must be an NMPCSolution or None, got {type(w).__name__}")
            if w is not None and (np.shape(w.X) != (Hp + 1, 3) or np.shape(w.U) != (Hp, 2)):
                raise DimensionError(f"warm_start[{i}] does not match the controller's horizon Hp = {Hp}")
        cold = np.array([w is None for w in warm], dtype=bool)
        X = np.repeat(x[:, None, :], Hp + 1, axis=1)  # cold start: the pose held, zero inputs
        U = np.zeros((N, Hp, 2))
        for i, w in enumerate(warm):
            if w is not None:
                X[i], U[i] = w.X, w.U
        return self._solve(x, ref, up, ur, own, cw, X, U, cold, keys, t_start)

    def _solve(
        self, x: np.ndarray, ref: np.ndarray, up: np.ndarray, ur: np.ndarray, own: np.ndarray, cw: np.ndarray,
        X: np.ndarray, U: np.ndarray, cold: np.ndarray, keys: Sequence[Hashable] | None, t_start: float,
    ) -> TeamRTIStep:  # fmt: skip
        """Run :meth:`solve` on checked arrays.

        ``X`` (N, Hp+1, 3) and ``U`` (N, Hp, 2) are the warm starts (overwritten), the pose held and zero
        inputs where ``cold`` (N,).
        """
        Hp, s = self.Hp, self.settings
        N = x.shape[0]
        # Members with non-finite data are failed, alone.
        data_ok = (np.isfinite(x).all(1) & np.isfinite(ref).reshape(N, -1).all(1) & np.isfinite(up).all(1)
                   & np.isfinite(ur).reshape(N, -1).all(1) & np.isfinite(cw) & (cw >= 0)
                   & np.isfinite(own).reshape(N, -1).all(1))  # fmt: skip
        # The linear terms that do not change over the iterations.
        wd = self.rti._wd
        b = ref.reshape(N, -1) * wd if wd is not None else ref.reshape(N, -1) @ self.Wfull  # W symmetric
        target = np.zeros((N, Hp, 3))
        target[:, :, :2] = own
        Wc = cw[:, None] * self.cmask  # (N, 3 Hp)
        b += Wc * target.reshape(N, -1)
        fu0 = -2.0 * (ur.reshape(N, -1) @ self.Rt)
        fu0[:, :2] -= 2.0 * (up @ s.S)  # from |U_0 - u(k-1)|_S^2 (S, R symmetric)
        timing = {"lin": 0.0, "build": 0.0, "kernel": 0.0, "eval": 0.0, "fallback": 0.0, "sweeps": 0.0}
        working = None
        if keys is not None:
            keys = list(keys)
            if len(keys) != N:
                raise DimensionError(f"keys must hold {N} entries (one per agent), got {len(keys)}")
            working = np.zeros((N, self.m), dtype=np.int8)
            kept = list(map(self._working.get, keys))
            have = [i for i, (w, c) in enumerate(zip(kept, cold.tolist())) if w is not None and not c]
            if have:  # each kept set shifted by one stage (one gather for the team)
                working[have] = np.array([kept[i] for i in have])[:, self._shift_rows]
        # The parameter vectors of the members (the controller's layout; no avoidance slots).
        P = np.zeros((N, self.ctrl._np))
        o = self.ctrl._poffsets
        P[:, 0:3], P[:, 3:5] = x, up
        P[:, o[2] : o[3]] = ref.reshape(N, -1)
        P[:, o[3] : o[4]] = ur.reshape(N, -1)
        P[:, o[6] : o[7]] = own.reshape(N, -1)
        P[:, o[7]] = cw
        members = np.flatnonzero(data_ok)
        problem = _TeamProblem(self, members, x, up, fu0, b, Wc, ref, ur, own, cw, P, working, timing)
        status = ["rti_nonfinite"] * N
        ok = np.zeros(N, dtype=bool)
        steps = np.zeros(N, dtype=int)
        qp_its = np.zeros(N, dtype=int)
        norm, first, defect, cost = (np.full(N, np.nan) for _ in range(4))
        if members.size:
            out = iterate(problem, X[members], U[members], np.zeros((members.size, Hp, 0)), self.single,
                          self.rti.tolerances)  # fmt: skip
            X[members], U[members] = out.X, out.U
            if members.size == N:
                status = list(out.status)
            else:
                for j, i in enumerate(members.tolist()):
                    status[i] = out.status[j]
            ok[members], steps[members], qp_its[members] = out.success, out.steps, out.qp_iterations
            norm[members], first[members], defect[members] = out.norm, out.first_norm, out.defect
            cost[members] = out.cost
            timing["sweeps"] = float(out.steps.max()) if out.steps.size else 0.0
        details: list[dict[str, Any]] = [
            {"step_norm": nm, "first_step_norm": fi, "defect": de, "rti_status": st, "rti_steps": sp, "fallback": None}
            for nm, fi, de, st, sp in zip(norm.tolist(), first.tolist(), defect.tolist(), status, steps.tolist())
        ]  # fmt: skip
        t1 = time.perf_counter()
        if keys is not None and working is not None:
            # rows of this call's own array (never written again: the next call allocates its own)
            for key, solved, row in zip(keys, ok.tolist(), working):
                if solved:
                    self._working[key] = row
                else:
                    self._working.pop(key, None)
        # Members the iteration did not solve: the controller's fallback (IPOPT), as the per-agent mode.
        infos: dict[int, Any] = {}
        if s.fallback == "ipopt":
            for i in members[~ok[members]]:
                start = None
                if np.isfinite(X[i]).all() and np.isfinite(U[i]).all():
                    start = NMPCSolution(X[i], U[i], np.zeros((Hp, 0)))
                _, info = self.ctrl._fallback(P[i], start, bool(cold[i]), 0.0, int(steps[i]), details[i])
                infos[int(i)] = info
                status[i], ok[i], cost[i], details[i] = info.status, info.success, info.cost, dict(info.details)
                X[i], U[i] = info.solution.X, info.solution.U
        timing["fallback"] = time.perf_counter() - t1
        cost[~ok] = np.nan
        norm[~ok] = np.nan
        timing["total"] = time.perf_counter() - t_start
        return TeamRTIStep(X, U, status, ok, steps, qp_its, norm, cost, timing, details, infos)

    def _step(
        self,
        idx: np.ndarray,
        x: np.ndarray,
        up: np.ndarray,
        fu0: np.ndarray,
        b: np.ndarray,
        Wc: np.ndarray,
        Xb: np.ndarray,
        Ub: np.ndarray,
        working: np.ndarray | None,
        timing: dict[str, float],
    ) -> tuple[np.ndarray, list[str], np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One Gauss-Newton QP of the members ``idx`` linearised at ``(Xb, Ub)`` (n, Hp+1, 3), (n, Hp, 2).

        Returns ``(solved (n,), statuses, predicted states (n, Hp+1, 3), inputs (n, Hp, 2), step inf-norms (n,),
        kernel iterations (n,))``; the kernel's working sets (``working``) are updated where solved.
        """
        Hp, nU = self.Hp, self.nU
        t0 = time.perf_counter()
        n = idx.size
        x0 = x[idx]
        if self.single:
            Xb = np.empty((n, Hp + 1, 3))
            Xb[:, 0] = x0
            for k in range(Hp):
                Xb[:, k + 1] = rk4_step(Xb[:, k], Ub[:, k], self.settings.T, self.settings.substeps)
        Xl = Xb.copy()
        Un = Ub.copy()
        good = np.isfinite(Xb).reshape(n, -1).all(1) & np.isfinite(Ub).reshape(n, -1).all(1)
        status = ["rti_nonfinite"] * n
        norm = np.full(n, np.nan)
        its = np.zeros(n, dtype=int)
        sel = np.flatnonzero(good)
        if sel.size == 0:
            return good, status, Xl, Un, norm, its
        if sel.size < n:
            Xb, Ub, x0 = Xb[sel], Ub[sel], x0[sel]
        rows = idx[sel]
        ns = sel.size
        (_, ev, _), inp_all, dx0_all, Gt_all, X_all, H_all = self._mapped(ns)
        inp, dx0, Gt = inp_all[:ns], dx0_all[:ns], Gt_all[:ns]
        inp[:, :, 0:3] = Xb[:, :-1]
        inp[:, :, 3:5] = Ub
        inp[:, :, 5:8] = Xb[:, 1:]
        np.subtract(x0, Xb[:, 0], out=dx0)
        if inp_all.shape[0] > ns:  # padding rows of a larger map: any finite data (the first agent's)
            inp_all[ns:] = inp[0]
            dx0_all[ns:] = dx0[0]
        ev()
        t1 = time.perf_counter()
        timing["lin"] += t1 - t0
        # Batched condensing: GfT = G' (ns, nU, 3 Hp), c = dX at dU = 0 (ns, 3 Hp).
        GfT = Gt[:, :nU, :]
        Wc_s = Wc[rows]
        wd = self.rti._wd
        Ub_f = Ub.reshape(ns, -1)
        if wd is not None and team_qp.AVAILABLE:  # diagonal W, compiled: the same products in three passes
            X = X_all[:ns]
            a, f = np.empty((ns, 3 * Hp)), np.empty((ns, nU))
            lo, hi = np.empty((ns, self.m)), np.empty((ns, self.m))  # the input boxes' rows, then the rate rows'
            team_qp.qp_vectors(Gt, Xb, wd + Wc_s, b[rows], Ub_f, up[rows], fu0[rows], *self._WuT_csr,
                               *self._Drate_csr, self.rate_rows, self.u_lo, self.u_hi, self.du_lo, self.du_hi,
                               X, a, f, lo, hi)  # fmt: skip
            # one symmetric rank-k product per member (numpy's X X' is BLAS syrk): symmetric to the last bit
            Xv = X[:, :nU, :]
            H = np.matmul(Xv, Xv.transpose(0, 2, 1), out=H_all[:ns])
            team_qp.add_pattern(H, *self._Wu2_csr)
        else:
            a, H, f, lo, hi = self._qp_numpy(Gt, Xb, Wc_s, b[rows], Ub_f, up[rows], fu0[rows], X_all[:ns], H_all[:ns])
        t2 = time.perf_counter()
        timing["build"] += t2 - t1
        w0 = None if working is None else working[rows]
        try:
            sol = self.solve_batch(H, f, self.A, lo, hi, working=w0)
            z = np.asarray(sol.z, dtype=float).reshape(ns, nU)
            found = np.asarray(sol.found, dtype=bool).reshape(ns) & np.isfinite(z).all(1)
            kstat = None if found.all() else np.asarray(sol.status).reshape(ns).astype(str).tolist()
            kits = np.asarray(sol.iterations, dtype=int).reshape(ns)
            kwork = np.asarray(sol.working, dtype=np.int8).reshape(ns, self.m)
        except Exception:  # a kernel that throws fails the members of this call, never the run
            z = np.full((ns, nU), np.nan)
            found = np.zeros(ns, dtype=bool)
            kstat, kits, kwork = ["failed"] * ns, np.zeros(ns, dtype=int), None
        t3 = time.perf_counter()
        timing["kernel"] += t3 - t2
        its[sel] = kits
        if kstat is None:  # every QP solved (the usual call)
            if sel.size == n:
                status = ["rti_solved"] * n
            else:
                for i in sel.tolist():
                    status[i] = "rti_solved"
        else:
            for i, fd, ks in zip(sel.tolist(), found.tolist(), kstat):
                status[i] = "rti_solved" if fd else "rti_qp_" + (ks if ks != _SOLVED else "failed")
        good[sel] = found
        every = sel.size == n and bool(found.all())  # every member solved (the usual call): slices, not selections
        fs = slice(None) if every else np.flatnonzero(found)
        to = slice(None) if every else sel[fs]  # type: ignore[index]
        count = n if every else fs.size  # type: ignore[union-attr]
        if count and team_qp.AVAILABLE:
            fi = self._arange(ns) if every else fs
            team_qp.apply_steps(Gt, a, x0, Ub, z, fi, self._arange(n) if every else to, self._u_bounds[0],
                                self._u_bounds[1], Xl, Un, norm)  # fmt: skip
        elif count:
            dU = z[fs]
            G_f = GfT if count == ns else GfT[fs]
            Xl[to, 0] = x0[fs]
            Xl[to, 1:] = (a[fs] + (dU[:, None, :] @ G_f)[:, 0]).reshape(count, Hp, 3)
            Un[to] = np.clip(Ub[fs] + dU.reshape(count, Hp, 2), self.settings.u_lower, self.settings.u_upper)
            norm[to] = np.max(np.abs(dU), axis=1)
        if count and working is not None and kwork is not None:
            working[rows[fs]] = kwork[fs]
        timing["build"] += time.perf_counter() - t3
        return good, status, Xl, Un, norm, its

    def _qp_numpy(
        self, Gt: np.ndarray, Xb: np.ndarray, Wc_s: np.ndarray, b: np.ndarray, Ub_f: np.ndarray, up: np.ndarray,
        fu0: np.ndarray, X_all: np.ndarray, H_all: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """Build the QPs of :meth:`_step` as batched numpy products (dense weights, or no numba).

        ``Gt`` (ns, nU + 1, 3 Hp) is ``G'`` with the row of ``c``; ``Wc_s``, ``b``, ``Ub_f``, ``up``, ``fu0`` the
        members' rows; ``X_all``, ``H_all`` scratch of the sizes of ``Gt`` and of the Hessians.  Returns
        ``(a, H, f, lo, hi)``: the states at ``dU = 0`` (ns, 3 Hp), the Hessians, gradients and bounds.
        """
        Hp, nU = self.Hp, self.nU
        ns = Gt.shape[0]
        GfT = Gt[:, :nU, :]
        c = Gt[:, nU, :]
        a = Xb[:, 1:].reshape(ns, -1) + c  # states at dU = 0
        wd = self.rti._wd
        if wd is not None:  # diagonal W (the default): 2 G' W G = X X', X = G' diag(sqrt(2 w))
            # (ns, 3 Hp): the stage weights (Q, Qf positive semidefinite: checked by the settings) plus the
            # consistency weights (cw >= 0: members with another are left out), so w >= 0
            w = wd + Wc_s
            # all of Gt scaled (its last row, c's, unused): one contiguous pass, faster than the strided rows of G'
            X = np.multiply(Gt, np.sqrt(2.0 * w)[:, None, :], out=X_all)[:, :nU, :]
            # one symmetric rank-k product per member (numpy's X X' is BLAS syrk): symmetric to the last bit
            H = np.matmul(X, X.transpose(0, 2, 1), out=H_all)
            _add_diagonals(H, self._Wu2_diagonals, self._Wu2)
            r = w * a - b
        else:
            # (G' W) per agent; W is block diagonal (Q per stage, Qf last): products with the 3 x 3 blocks.
            Gr = GfT.reshape(ns, nU, Hp, 3)
            GW4 = Gr @ self.settings.Q
            GW4[:, :, -1, :] = Gr[:, :, -1, :] @ self.settings.Qf
            GW = GW4.reshape(ns, nU, 3 * Hp)
            GW += GfT * Wc_s[:, None, :]
            r = a @ self.Wfull - b + Wc_s * a
            H = np.matmul(GW, GfT.transpose(0, 2, 1), out=H_all)
            H += self.Wu
            H *= 2.0
        f = 2.0 * (np.matmul(GfT, r[:, :, None])[:, :, 0] + Ub_f @ self.Wu) + fu0
        DU = Ub_f @ self.D.T
        DU[:, :2] -= up
        DUr = DU[:, self.rate_rows]
        lo, hi = np.empty((ns, self.m)), np.empty((ns, self.m))  # the input boxes' rows, then the rate rows'
        np.subtract(self.u_lo, Ub_f, out=lo[:, :nU])
        np.subtract(self.du_lo, DUr, out=lo[:, nU:])
        np.subtract(self.u_hi, Ub_f, out=hi[:, :nU])
        np.subtract(self.du_hi, DUr, out=hi[:, nU:])
        return a, H, f, lo, hi

    def _evaluate(self, P: np.ndarray, U: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rollouts (k, Hp+1, 3) from ``x`` (k, 3) and true costs (k,) of inputs ``U`` (k, Hp, 2), parameters ``P``.

        ``P`` (k, n_p) are the members' parameter rows.

        The controller's true-cost function (:func:`~dmpc.controllers.nmpc.objective.true_cost_function`,
        the one the per-agent mode evaluates) mapped over the members in one call.
        """
        k = U.shape[0]
        ev, Ub, Pb, Xb, Jb = self._evaluator(k)
        Ub[:k], Pb[:k] = U, P
        if Ub.shape[0] > k:
            Ub[k:], Pb[k:] = U[0], P[0]
        ev()
        X = np.empty((k, self.Hp + 1, 3))
        X[:, 0], X[:, 1:] = x, Xb[:k]
        return X, Jb[:k].copy()

    def _evaluator(self, n: int) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return the true-cost function mapped over at least ``n`` members with its bound arrays (cached per size)."""
        got = self._evals.get(n)
        if got is None:
            n = _map_size(n, self._evals)  # as the linearisation's maps (_mapped)
            got = self._evals.get(n)
        if got is None:
            fun = self.rti.true_cost.map(n, self.parallel)
            Ub = np.zeros((n, self.Hp, 2))
            Pb = np.zeros((n, self.ctrl._np))
            W = np.tile(self.rti.weights, (n, 1))
            Xb = np.zeros((n, self.Hp, 3))
            Jb = np.zeros(n)
            Sb = np.zeros(0)
            buf, ev = fun.buffer()
            for i, arr in enumerate((Ub, Pb, W)):
                buf.set_arg(i, memoryview(arr.reshape(-1)))
            for i, arr in enumerate((Xb, Jb, Sb)):
                buf.set_res(i, memoryview(arr.reshape(-1)))
            got = (ev, Ub, Pb, Xb, Jb, W, Sb, buf)  # W, Sb, buf: kept alive with the buffers bound to them
            if len(self._evals) >= _MAPS_KEPT:
                self._evals.clear()
            self._evals[n] = got
        return got[:5]

    def _cost(
        self, X: np.ndarray, U: np.ndarray, ref: np.ndarray, ur: np.ndarray, up: np.ndarray, own: np.ndarray,
        cw: np.ndarray,
    ) -> np.ndarray:  # fmt: skip
        """NLP cost (n,) of the points ``X (n, Hp+1, 3)``, ``U (n, Hp, 2)`` (see ``RTISolver.cost``)."""
        n = X.shape[0]
        rti = self.rti
        e = X[:, 1:].reshape(n, -1) - ref.reshape(n, -1)
        # diagonal weights (the default) as the per-agent cost takes them: sums of w e^2, no dense products
        J = np.einsum("ij,ij->i", e * rti._wd if rti._wd is not None else e @ self.Wfull, e)
        Uf = U.reshape(n, -1)
        du = Uf - ur.reshape(n, -1)
        dd = Uf.copy()
        dd[:, 2:] -= Uf[:, :-2]
        dd[:, :2] -= up
        J += np.einsum("ij,ij->i", du * rti._rd if rti._rd is not None else du @ self.Rt, du)
        J += np.einsum("ij,ij->i", dd * rti._sd if rti._sd is not None else dd @ self.St, dd)
        ep = X[:, 1 : self.Hp, :2] - own[:, : self.Hp - 1]
        J += cw * np.sum(ep * ep, axis=(1, 2))
        return J

    # ------------------------------------------------------------------ the team loop
    def decide(self, agents: Sequence[AgentData], inboxes: Sequence[Inbox]) -> list[Decision]:
        """Return the decisions of the acting agents (the per-agent RTI decisions, computed as one team call).

        Each agent's reference is the one ``controller.reference`` builds from its inbox (computed for the
        team by :meth:`_references`); its warm start is its
        shifted previous solution (when ``warm_start``), its feedforward the input implied by the
        reference path; its workspace keeps the new solution (or the shifted point on a failure), and a
        failed member applies its own fallback (:func:`~dmpc.controllers.contract.settle`).
        """
        t0 = time.perf_counter()
        ctrl, s, Hp = self.ctrl, self.settings, self.Hp
        n = len(agents)
        x = np.array([a.x for a in agents], dtype=float).reshape(n, 3)
        R = self._references(agents, inboxes, x)
        up = np.array([a.u_prev for a in agents], dtype=float).reshape(n, 2)
        prev = [a.workspace.solution if s.warm_start else None for a in agents]
        Xw, Uw, cold = self._shift(prev, x)
        ur = self._input_reference(x, R) if s.feedforward else np.zeros((n, Hp, 2))
        own = np.zeros((n, Hp, 2))
        cw = np.zeros(n)
        if s.consistency > 0:
            planned = [i for i, a in enumerate(agents) if a.plan is not None]
            if planned:
                plans = [agents[i].plan for i in planned]
                states = stacked_states(plans)  # the usual step: the batch's own rollout, in the agents' order
                own[planned] = (states if states is not None else np.array([p.states for p in plans]))[:, :, :2]
                cw[planned] = s.consistency
        t1 = time.perf_counter()
        res = self._solve(x, R, up, ur, own, cw, Xw.copy(), Uw.copy(), cold, [a.id for a in agents], t1)
        t2 = time.perf_counter()
        # The team call's time split evenly; a member that fell back to IPOPT also carries its own IPOPT time.
        per_agent = max(t2 - t1 - res.timing.get("fallback", 0.0), 0.0) / max(n, 1)
        empty = np.zeros((Hp, 0))
        batch = PlanBatch()  # the plans' states (and their shifted plans' states) rolled out together
        success, status, cost = res.success.tolist(), res.status, res.cost.tolist()
        steps, qp_its = res.steps.tolist(), res.qp_iterations.tolist()
        first = R[:, 0].copy()
        X, U, fell_of, compiled = res.X, res.U, res.infos, self.compiled  # X, U: this call's own arrays
        predicted = X.copy()  # the rows of each member's NMPCInfo.predicted (the workspace keeps X's)
        # The plans' first inputs, computed once for the team (read-only, as NMPCPlan.first_input keeps them); a
        # plan is usable (settle's rule) where its member succeeded and its first input is finite.
        u0 = U[:, 0].copy()
        u0.setflags(write=False)
        usable = (res.success & np.isfinite(u0).all(axis=1)).tolist()
        warm = (~cold).tolist()
        # The members' rows of the team's arrays, made by one C-level pass each (``list`` of an array: the views
        # ``a[i]`` indexing makes one by one), for the usual members' records below.
        X_rows, U_rows, P_rows, R_rows, first_rows, u0_rows = map(list, (X, U, predicted, R, first, u0))
        batch.source = (U_rows, U)  # the usual members' inputs: rows of U (their shifted plans' from U, shifted)
        out: list[Decision] = []
        sols: list[NMPCSolution] = []  # the usual members' solutions (rows of X and U), in order
        for i, agent in enumerate(agents):
            details = res.details[i]  # this call's own dict, completed here
            details["qp_iterations"], details["compiled"], details["team_rti"] = qp_its[i], compiled, True
            fell = fell_of.get(i) if fell_of else None
            if usable[i] and fell is None:  # the usual member: solved by the iteration, its plan usable
                Ui = U_rows[i]
                sol = _solution(X_rows[i], Ui, empty)
                sols.append(sol)
                ws = agent.workspace
                ws.solution = sol
                info = _info(status[i], True, per_agent, steps[i], cost[i], P_rows[i], 0.0, warm[i], sol, details)
                if ws.warned or 2 * ws.rti_fallbacks <= ws.decisions + 1:  # this decision cannot make it warn
                    ws.decisions += 1
                else:
                    ws.count(info, agent.id)
                step = StepInfo(status[i], True, per_agent, steps[i], {"reference": first_rows[i], "slack": 0.0}, info)
                out.append(Decision(_reference(R_rows[i], None), batch.plan(ctrl, agent.x, Ui, u0_rows[i]), step,
                                    False))  # fmt: skip
                continue
            ok = success[i]
            t_i = per_agent + (fell.solve_time if fell is not None else 0.0)
            if ok:
                Ui, Xi = U[i].copy(), X[i]
                sol = fell.solution if fell is not None else NMPCSolution(Xi, Ui, empty)
                agent.workspace.solution = sol
            else:  # a failed member keeps its shifted point (the pose held and zero inputs without one)
                Ui, Xi = Uw[i], Xw[i]
                sol = NMPCSolution(Xi, Ui, empty)
                agent.workspace.solution = None if cold[i] else sol
            info = NMPCInfo(status[i], ok, t_i, steps[i] if fell is None else fell.iterations, cost[i], Xi.copy(), 0.0,
                            not cold[i], sol, details)  # fmt: skip
            agent.workspace.count(info, agent.id)
            step = StepInfo(info.status, ok, t_i, info.iterations, {"reference": first[i], "slack": 0.0}, info)
            plan = NMPCPlan(ctrl, agent.x, Ui, batch) if ok else None
            out.append(settle(ctrl, agent, NMPCReference(R[i]), plan, step))
        self._solutions = (sols, X, U) if len(sols) == n else None
        t3 = time.perf_counter()
        self.last_timing = {"prepare": t1 - t0, "lin": res.timing["lin"], "build": res.timing["build"],
                            "kernel": res.timing["kernel"], "eval": res.timing["eval"],
                            "fallback": res.timing["fallback"], "finish": t3 - t2, "total": t3 - t0,
                            "sweeps": res.timing["sweeps"]}  # fmt: skip
        return out

    def _references(self, agents: Sequence[AgentData], inboxes: Sequence[Inbox], x: np.ndarray) -> np.ndarray:
        """``controller.reference(agent, inbox).poses`` of every agent (n, Hp, 3), combined over the team.

        Each distinct message (a neighbour's broadcast, heard by several agents, or the leader's) is read
        once: the predicted poses of all the unicycle broadcasts of horizon ``Hp`` in one array
        conversion, any other message as ``team._positions`` / ``team._poses`` read it; the weighted
        averages of positions and of heading vectors are sums over each agent's edges (one reduceat), the
        headings' unwrapping and alignment are array operations.  Without avoidance slots (``M = 0``) there are no
        obstacles and no keep-right shift, so this is the whole of the per-agent reference.
        """
        Hp = self.Hp
        n = len(agents)
        # The edges, gathered by C-level passes over the inboxes: the neighbours' (in each inbox's order), then the
        # pinned agents' leader edges; a stable sort by receiver puts each agent's leader edge after its
        # neighbours' (the order the per-agent reference sums them in).
        nbs = [inbox.neighbors for inbox in inboxes]
        pairs = list(chain.from_iterable(nb.values() for nb in nbs))  # (a_ij, message) per neighbour edge
        pinned = [i for i, (a, inbox) in enumerate(zip(agents, inboxes)) if inbox.leader is not None and a.pinning > 0]
        nb_rows = np.repeat(np.arange(n), list(map(len, nbs)))
        nb_msgs = list(map(itemgetter(1), pairs))
        ld_msgs = [inboxes[i].leader for i in pinned]
        # Each distinct message one column (the leader's keyed apart: its message object is never a neighbour's).
        msgs: list[Any] = []
        leaders: list[bool] = []
        e_cols = []
        for group, is_leader in ((nb_msgs, False), (ld_msgs, True)):
            distinct = list({id(m): m for m in group}.values())  # in order of first appearance
            col_of = {id(m): j for j, m in enumerate(distinct, len(msgs))}
            e_cols.append(np.fromiter(map(col_of.__getitem__, map(id, group)), dtype=np.intp, count=len(group)))
            msgs.extend(distinct)
            leaders.extend([is_leader] * len(distinct))
        e_row_all = np.concatenate([nb_rows, np.asarray(pinned, dtype=np.intp)])
        order = np.argsort(e_row_all, kind="stable")
        e_row = e_row_all[order]
        e_col = np.concatenate(e_cols)[order]
        e_w = np.concatenate([np.fromiter(map(itemgetter(0), pairs), dtype=float, count=len(pairs)),
                              np.array([agents[i].pinning for i in pinned], dtype=float)])[order]  # fmt: skip
        # the sender of each edge (its formation offset), -1 for the leader
        e_from = np.concatenate([np.fromiter(chain.from_iterable(nbs), dtype=np.intp, count=len(pairs)),
                                 np.full(len(pinned), -1, dtype=np.intp)])[order]  # fmt: skip
        # Formation offsets: each edge's sender's offset (in its receiver's table) and each agent's own.
        own_off = np.zeros((n, 2))
        off_rows = np.zeros(0, dtype=np.intp)  # edges with a formation offset
        off_of = np.zeros((0, 2))  # their offsets
        if any(a.offsets is not None for a in agents):
            table = agents[0].offsets
            shared = table is not None and all(a.offsets is table for a in agents)
            if shared:  # one table for the team (the loop's): fancy indexing
                own_off[:] = table[[a.id for a in agents]]
                off_rows = np.flatnonzero(e_from >= 0)
                off_of = np.asarray(table, dtype=float)[e_from[off_rows]].reshape(-1, 2)
            else:
                has = np.array([a.offsets is not None for a in agents], dtype=bool)
                off_rows = np.flatnonzero((e_from >= 0) & has[e_row])
                off_of = np.array([agents[e_row[q]].offsets[e_from[q]] for q in off_rows.tolist()],
                                  dtype=float).reshape(-1, 2)  # fmt: skip
                for i, a in enumerate(agents):
                    if a.offsets is not None:
                        own_off[i] = a.offsets[a.id]
        P, C, pose = self._columns(msgs, leaders)
        R = np.empty((n, Hp, 3))
        heard = np.zeros(n, dtype=bool)
        headings = np.zeros(n, dtype=bool)
        if team_qp.AVAILABLE:  # the sums, quotients and headings below in one compiled pass (the same operations)
            off_w = np.zeros(e_row.size)
            off_all = np.zeros((e_row.size, 2))
            off_w[off_rows] = e_w[off_rows]
            off_all[off_rows] = off_of
            team_qp.combine_references(P, C, pose, e_row.astype(np.int64), e_col.astype(np.int64), e_w, off_w,
                                       off_all, own_off, x, R, heard, headings)  # fmt: skip
        elif e_row.size:
            rows, ci, w = e_row, e_col, e_w
            # The weighted sums over each agent's edges: the edges are listed agent by agent (rows ascending),
            # so each agent's are one contiguous run, summed by one reduceat (one sender twice: both terms).
            counts = np.bincount(rows, minlength=n)
            has = np.flatnonzero(counts)
            starts = (np.cumsum(counts) - counts)[has]
            PC = np.concatenate([P, C], axis=2).reshape(len(msgs), -1)  # (M, Hp * 4)
            sums = np.zeros((n, Hp * 4))
            sums[has] = np.add.reduceat(w[:, None] * PC[ci], starts, axis=0)
            sums = sums.reshape(n, Hp, 4)
            pos, cs = sums[:, :, :2], sums[:, :, 2:]
            total = np.bincount(rows, weights=w, minlength=n)
            if off_rows.size:  # sum_j a_ij delta_j, subtracted from the weighted positions
                er = rows[off_rows]
                shift = np.stack([np.bincount(er, weights=w[off_rows] * off_of[:, c], minlength=n)
                                  for c in range(2)], axis=1)  # fmt: skip
                pos -= shift[:, None, :]
            headings[rows[pose[ci]]] = True
            heard = total != 0.0
            if heard.all():  # the usual team: every agent heard someone
                R[:, :, :2] = pos / total[:, None, None] + own_off[:, None, :]
            else:
                R[heard, :, :2] = pos[heard] / total[heard, None, None] + own_off[heard, None, :]
        if not team_qp.AVAILABLE and np.any(heard & headings):
            k = heard & headings
            th = np.unwrap(np.arctan2(cs[k, :, 1], cs[k, :, 0]), axis=1)
            R[k, :, 2] = th - 2 * np.pi * np.round((th[:, :1] - x[k, 2:3]) / (2 * np.pi))
        for i in np.flatnonzero(~(heard & headings)):  # alone, or no unicycle among the sources: own headings
            a = agents[i]
            own = a.plan.states if a.plan is not None else np.tile(a.x, (Hp, 1))
            if heard[i]:
                R[i, :, 2] = own[:, 2]
            else:
                R[i] = own
        return R

    def _columns(self, msgs: Sequence[Any], leaders: Sequence[bool]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions (M, Hp, 2), heading vectors (M, Hp, 2; zero without headings) and "has headings" (M,).

        The unicycle broadcasts with a plan of ``Hp`` poses (every member of a team step) are converted in one
        call; any other message (the leader, another horizon, another kind) as the per-agent reference reads it.
        """
        Hp = self.Hp
        M = len(msgs)
        P = np.zeros((M, Hp, 2))
        C = np.zeros((M, Hp, 2))
        has = np.zeros(M, dtype=bool)
        # the messages' own arrays of their plans (made once per message, shared by its receivers)
        plans = [None if ld or m.kind not in POSE_KINDS else predicted_states(m) for m, ld in zip(msgs, leaders)]
        fast = [j for j, a in enumerate(plans) if a is not None and a.shape == (Hp, 3)]
        if fast:
            poses = np.array([plans[j] for j in fast])  # (F, Hp, 3)
            at = slice(0, len(fast)) if fast[-1] == len(fast) - 1 else fast  # the neighbours' come first
            P[at] = poses[:, :, :2]
            th = poses[:, :, 2]
            C[at, :, 0], C[at, :, 1] = np.cos(th), np.sin(th)
            has[at] = True
        done = set(fast)
        for j in range(M):
            if j in done:
                continue
            msg = msgs[j]
            if leaders[j]:
                traj = _poses(msg, Hp) if msg.state_array.size == 3 else None
                P[j] = traj[:, :2] if traj is not None else _positions(msg, Hp)
                th = traj[:, 2] if traj is not None else None
            else:
                P[j] = _positions(msg, Hp)
                th = _poses(msg, Hp)[:, 2] if msg.kind in POSE_KINDS else None
            if th is not None:
                C[j, :, 0], C[j, :, 1] = np.cos(th), np.sin(th)
                has[j] = True
        return P, C, has

    def _shift(self, prev: Sequence[NMPCSolution | None], x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``controller.shift(solution, x)`` of every agent that has a solution, as array operations.

        Returns the warm starts ``X`` (n, Hp+1, 3) and ``U`` (n, Hp, 2), with the pose held and zero inputs
        where there is no solution, and that mask, ``cold`` (n,).
        """
        n, Hp = len(prev), self.Hp
        X = np.repeat(x[:, None, :], Hp + 1, axis=1)
        U = np.zeros((n, Hp, 2))
        cold = np.array([p is None for p in prev], dtype=bool)
        have = np.flatnonzero(~cold)
        if not have.size:
            return X, U, cold
        last = self._solutions
        if last is not None and have.size == n and len(last[0]) == n and all(map(is_, prev, last[0])):
            Xs, Us = last[1], last[2]  # the last call's solutions, in order: rows of its own X and U (same numbers)
        else:
            Xs = np.array([prev[i].X for i in have])  # type: ignore[union-attr]
            Us = np.array([prev[i].U for i in have])  # type: ignore[union-attr]
        U[have, :-1], U[have, -1] = Us[:, 1:], Us[:, -1]
        X[have, 1:-1] = Xs[:, 2:]
        # the last pose one RK4 step on: the rollout's arithmetic (the per-agent shift's, rk4_pose)
        X[have, -1] = rollouts(Xs[:, -1], Us[:, -1:], self.settings.T, self.settings.substeps)[:, 0]
        return X, U, cold

    def _input_reference(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """``team.input_reference`` of every agent (n, Hp, 2), as array operations."""
        s = self.settings
        path = np.concatenate([x[:, None, :], ref], axis=1)
        d = np.diff(path, axis=1)[:, 1:] / s.T  # (n, Hp-1, 3)
        d = np.concatenate([d[:, :1], d], axis=1)
        th = ref[:, :, 2]
        v = d[:, :, 0] * np.cos(th) + d[:, :, 1] * np.sin(th)
        return np.clip(np.stack([v, d[:, :, 2]], axis=2), s.u_lower, s.u_upper)
