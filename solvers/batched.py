"""Exact batched solver for a team of agents sharing one QP shape (SPEC section 9).

All agents solve ``min 0.5 z'Pz + q_i'z  s.t.  l_i <= C z <= u_i`` with the
same ``P`` and ``C``.  :class:`BatchedQP` enumerates active sets for the
whole team at once, with every step vectorised over agents:

1. identical rows of ``C`` are merged once (tightest bounds per agent), so
   the duplicate first rows of the ``u`` and ``du`` blocks never make a
   KKT system singular;
2. the unconstrained minimiser ``z0 = -P^{-1} q`` of every agent in one matrix
   product, accepted where it is feasible (it is then the optimum);
3. for the others, each agent's previous active set (the closed loop changes
   slowly, so it is usually still optimal), else the rows ``z0`` violates, is
   solved exactly: the equality-constrained KKT systems of all agents, padded
   to one size, in one batched ``numpy.linalg.solve`` on the Schur complement
   ``C_A P^-1 C_A'`` (all sub-blocks of one constant matrix ``C P^-1 C'``);
4. agents whose candidate fails the KKT check get a new candidate by the
   primal-dual active-set rule (Hintermueller, Ito and Kunisch, SIAM J. Optim.
   2002), again for all of them at once, for at most ``max_rounds`` rounds;
5. the few that are left go to DAQP, warm-started from their previous working
   set.  An infeasible agent is flagged there, alone.

That is the ``backend="numpy"`` path.  The default backend, where numba is available, is the
compiled kernel of :mod:`solvers.kernel` (a warm-started dual active-set method per agent, in
one compiled loop), with the same acceptance rule and the same answers.

Exactness: for a strictly convex QP the KKT conditions are necessary and
sufficient and their solution is unique.  A candidate signed active set
gives, by an exact linear solve, ``z`` and ``y`` with stationarity
``P z + q + C'y = 0`` holding by construction and the active rows at their
bounds.  It is accepted only when every row satisfies ``l <= Cz <= u`` (to
``primal_tol``) and every multiplier has the right sign (``y >= 0`` on upper
bounds, ``<= 0`` on lower ones, to ``dual_tol``).  Then all KKT conditions
hold, so ``z`` is *the* optimum -- the point an exact active-set solver such
as DAQP returns, up to rounding.  Candidates only decide how fast the answer
is found, never which answer.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

from . import kernel, verify
from .base import FAILED, INFEASIBLE, MAX_ITER, SOLVED, Solution
from .daqp_backend import DEFAULT_SETTINGS as DAQP_SETTINGS
from .errors import QPError
from .qp import check_constraints, check_hessian
from .qpsolvers_backend import merge_rows
from .registry import BackendInfo, register
from .settings import Setting, check, daqp_schema

#: How an agent's solution was obtained (``BatchedSolution.method``).
UNCONSTRAINED, WARM_SET, ENUMERATED, FALLBACK = 0, 1, 2, 3


@dataclass
class BatchedSolution:
    """Result of :meth:`BatchedQP.solve` for N agents.

    Attributes
    ----------
    z : numpy.ndarray, shape (N, nz)
        Primal solutions (NaN rows where not found).
    y : numpy.ndarray, shape (N, nc)
        Multipliers, OSQP convention (positive on active upper bounds).
    status : numpy.ndarray of str, shape (N,)
        ``"solved"``, ``"infeasible"``, ``"failed"`` or ``"max_iter"`` per agent.
    found : numpy.ndarray of bool, shape (N,)
    iterations : numpy.ndarray of int, shape (N,)
        Candidate active sets tried (0 when unconstrained), plus DAQP
        iterations for agents that fell back to it.
    method : numpy.ndarray of int, shape (N,)
        :data:`UNCONSTRAINED`, :data:`WARM_SET` (previous active set still
        optimal), :data:`ENUMERATED` (found by the batched active-set rounds)
        or :data:`FALLBACK` (DAQP).
    solve_time : float
        Wall time of the whole call in seconds.
    stats : dict
        Counts per method (``unconstrained``, ``warm_hits``, ``enumerated``,
        ``fallbacks``, ``infeasible``, ``recovered``, ``inaccurate``) and ``rounds`` (batched rounds run).
    residuals : numpy.ndarray, shape (N, 3)
        ``(primal, dual, complementarity)`` of each answer, checked after the solve
        (:mod:`solvers.verify`); a status is ``"solved"`` only when they are within the tolerances.
    """

    z: np.ndarray
    y: np.ndarray
    status: np.ndarray
    found: np.ndarray
    iterations: np.ndarray
    method: np.ndarray
    solve_time: float
    stats: dict[str, int] = field(default_factory=dict)
    residuals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def solution(self, i: int) -> Solution:
        """Return agent ``i``'s result as a :class:`~solvers.base.Solution`."""
        return Solution(
            self.z[i].copy(), self.y[i].copy(), str(self.status[i]), int(self.iterations[i]),
            self.solve_time / max(1, self.z.shape[0]), bool(self.found[i]),
            {"method": int(self.method[i]), **({"residuals": self.residuals[i].copy()} if self.residuals.size else {})},
        )  # fmt: skip


class BatchedQP:
    """Solve the QPs of N agents sharing ``P`` and ``C`` in one call, exactly.

    Parameters
    ----------
    P : array_like, shape (nz, nz)
        Shared symmetric positive definite Hessian.
    C : array_like, shape (nc, nz)
        Shared constraint matrix.
    max_rounds : int, optional
        Batched active-set rounds before the remaining agents go to DAQP.
    min_yield : float, optional
        Stop the rounds early when one (after the first) solves less than
        this fraction of the agents it tried.
    max_batch_active : int, optional
        Candidates with more active rows go to DAQP directly (batched fresh
        factorisations lose to DAQP's incremental ones for large sets).
    primal_tol, dual_tol : float, optional
        Absolute acceptance tolerances of a candidate on ``l <= Cz <= u`` and on the multiplier signs.
    daqp_settings : dict, optional
        Settings of the DAQP fallback.
    backend : {"auto", "kernel", "numpy"}
        ``"kernel"``: the compiled dual active-set kernel of :mod:`solvers.kernel` (one compiled loop
        over the agents, warm-started working sets; ``max_rounds``, ``min_yield``,
        ``max_batch_active`` and ``daqp_settings`` then do not apply); ``"numpy"``: the vectorised
        enumeration described above, with DAQP for the rest; ``"auto"`` (default): the kernel when
        numba is available.  :attr:`backend` says which one runs.
    engine : str, optional
        Deprecated name of ``backend`` (the word "engine" now names :func:`dmpc.simulate`'s choice
        between the per-agent loop and the array engine); accepted with a ``DeprecationWarning``.

    Notes
    -----
    The object remembers each agent's last active set (agents are identified
    by their row index in ``q``); :meth:`reset` forgets them, and a call
    with a different N resets automatically.
    """

    def __init__(
        self,
        P: np.ndarray,
        C: np.ndarray,
        max_rounds: int = 4,
        min_yield: float = 0.3,
        max_batch_active: int = 8,
        primal_tol: float = 1e-9,
        dual_tol: float = 1e-10,
        daqp_settings: dict[str, Any] | None = None,
        backend: str = "auto",
        engine: str | None = None,
    ):
        self.P = check_hessian(P)
        self.C = check_constraints(C, self.P.shape[0])
        self.nz, self.nc = self.C.shape[1], self.C.shape[0]
        self.max_rounds = int(max_rounds)
        self.min_yield = float(min_yield)
        self.max_batch_active = int(max_batch_active)
        self.primal_tol = float(primal_tol)
        self.dual_tol = float(dual_tol)
        chol = scipy.linalg.cho_factor(self.P)
        Pinv = scipy.linalg.cho_solve(chol, np.eye(self.nz))
        self._Pinv = 0.5 * (Pinv + Pinv.T)
        self._Cr, self._group = merge_rows(self.C)  # reduced (merged) rows
        self.ng = self._Cr.shape[0]
        first = np.full(self.ng, -1)
        for i, g in enumerate(self._group):
            if first[g] < 0:
                first[g] = i
        self._first = first
        self._dups = [(i, int(g)) for i, g in enumerate(self._group) if first[g] != i]
        self._CrT = self._Cr.T.copy()
        self._agg = np.zeros((self.nc, self.ng))  # sums original-row multipliers per merged row
        self._agg[np.arange(self.nc), self._group] = 1.0
        self._CPinv = self._Cr @ self._Pinv  # (ng, nz)
        G = self._CPinv @ self._Cr.T
        self._G = 0.5 * (G + G.T)  # (ng, ng)
        self._Gdiag = np.maximum(np.diag(self._G).copy(), 1e-300)
        self._c = 1.0 / self._Gdiag  # PDAS scaling
        # Padded Schur-complement source: the active rows of C P^-1 C' plus nz identity "dummy" rows, so that a
        # KKT system padded from k to kmax rows is block-diagonal with an identity block (exact zero multipliers).
        ext = np.zeros((self.ng + self.nz, self.ng + self.nz))
        ext[: self.ng, : self.ng] = self._G
        ext[self.ng :, self.ng :] = np.eye(self.nz)
        self._Gext = ext
        self._daqp_settings = check("BatchedQP daqp_settings", daqp_settings or {}, daqp_schema())
        self._model: Any = None
        if engine is not None:
            warnings.warn("BatchedQP(engine=...) is deprecated: use backend=... (same values)", DeprecationWarning, 2)
            backend = engine
        if backend not in BACKENDS:
            raise QPError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if backend == "kernel" and not kernel.AVAILABLE:
            raise QPError("backend='kernel' needs numba, which is not available here; use backend='auto' or 'numpy'")
        #: ``"kernel"`` (the compiled dual active-set kernel, :mod:`solvers.kernel`) or ``"numpy"``
        #: (enumeration + DAQP).
        auto = "kernel" if kernel.AVAILABLE else "numpy"
        self.backend = auto if backend == "auto" else backend
        self._kernel = None
        if self.backend == "kernel":
            self._kernel = kernel.SharedKernel(self.P, self.C, primal_tol=self.primal_tol)
        self._cond = self._kernel.cond if self._kernel is not None else float(kernel.exact_cond(self.P))
        self.reset()

    @property
    def engine(self) -> str:
        """Deprecated name of :attr:`backend`."""
        warnings.warn("BatchedQP.engine is deprecated: use BatchedQP.backend", DeprecationWarning, 2)
        return self.backend

    def reset(self, N: int = 0) -> None:
        """Forget every agent's previous active set."""
        self._N = N
        self._act = np.zeros((N, self.ng), dtype=np.int8)  # +1 upper, -1 lower, 0 inactive
        self._work = np.zeros((N, self.nc), dtype=np.int8)  # the kernel's working sets (original rows)
        self._stall: list[np.ndarray] = []

    # ------------------------------------------------------------------ checks
    def _check(self, q: np.ndarray, l: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q = np.asarray(q, dtype=float)
        l = np.asarray(l, dtype=float)
        u = np.asarray(u, dtype=float)
        if q.ndim != 2 or q.shape[1] != self.nz:
            raise QPError(f"q must have shape (N, {self.nz}), got shape {q.shape}")
        N = q.shape[0]
        if l.shape != (N, self.nc) or u.shape != (N, self.nc):
            raise QPError(f"l and u must have shape ({N}, {self.nc}), got {l.shape} and {u.shape}")
        if not np.isfinite(q).all():
            raise QPError("q must be finite")
        kernel.check_bounds(l, u, ("l", "u"), "agent")
        return q, l, u

    def _merged_bounds(self, l: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = l[:, self._first].copy(), u[:, self._first].copy()
        for i, g in self._dups:
            np.maximum(lo[:, g], l[:, i], out=lo[:, g])
            np.minimum(hi[:, g], u[:, i], out=hi[:, g])
        return lo, hi

    # ------------------------------------------------------------------ one batched KKT round
    def _kkt(self, act, CZ0, lo_t, hi_t, lo, hi, eq):
        """Solve the equality-constrained QPs of the rows ``act != 0``; return (ok, y (n, ng), cz (n, ng)).

        Agents are bucketed by active-set size (1, 2, 3-4, 5-8, ...) so that padding stays small.
        """
        n, ng = act.shape
        on = act != 0
        k = on.sum(axis=1)
        usable = k <= self.nz
        y = np.zeros((n, ng))
        lo_k = 1
        kmax_all = int(k[usable].max()) if usable.any() else 0
        while lo_k <= kmax_all:
            hi_k = 2 * lo_k - 1 if lo_k > 2 else lo_k
            sel = np.flatnonzero(usable & (k >= lo_k) & (k <= hi_k))
            lo_k = hi_k + 1
            if not sel.size:
                continue
            if hi_k == 1:  # one active row: lam = (c'z0 - b) / (c' P^-1 c), no system to build
                rows, cols = np.nonzero(on[sel])
                ar = sel[rows]
                bnd = np.where(act[ar, cols] > 0, hi[ar, cols], lo[ar, cols])
                fin = np.isfinite(bnd)
                if not fin.all():
                    usable[ar[~fin]] = False
                y[ar, cols] = np.where(fin, CZ0[ar, cols] - bnd, 0.0) / self._Gdiag[cols]
                continue
            sub = on[sel]
            kmax = int(k[sel].max())
            rows, cols = np.nonzero(sub)
            pos = (np.cumsum(sub, axis=1) - 1)[rows, cols]
            idx = np.broadcast_to(ng + np.arange(kmax), (sel.size, kmax)).copy()
            idx[rows, pos] = cols
            S = self._Gext[idx[:, :, None], idx[:, None, :]]
            ar, sr = sel[rows], act[sel[rows], cols]
            bnd = np.where(sr > 0, hi[ar, cols], lo[ar, cols])
            fin = np.isfinite(bnd)
            if not fin.all():
                usable[ar[~fin]] = False
            r = np.zeros((sel.size, kmax))
            r[rows, pos] = np.where(fin, CZ0[ar, cols] - bnd, 0.0)
            lam, singular = _solve_spd_batch(S, r)
            if singular.any():  # dependent active rows: such a candidate is rejected (DAQP never needs one)
                usable[sel[singular]] = False
            y[ar, cols] = lam[rows, pos]
        cz = CZ0 - y @ self._G
        ok = usable & np.all((cz <= hi_t) & (cz >= lo_t), axis=1)
        sgn = y * act >= -self.dual_tol
        if eq is not None:
            sgn |= eq
        return ok & np.all(sgn, axis=1), y, cz

    def _next_sets(self, y, cz, lo, hi) -> np.ndarray:
        """Primal-dual active-set rule: rows whose estimate ``y + c (Cz - bound)`` has the active sign."""
        with np.errstate(invalid="ignore"):
            t_up = y + self._c * (cz - hi)
            t_lo = y + self._c * (cz - lo)
        up = t_up > 0  # NaN (inf - inf) compares False
        dn = t_lo < 0
        both = up & dn
        if both.any():
            up &= ~(both & (-t_lo > t_up))
            dn &= ~up
        return up.astype(np.int8) - dn.astype(np.int8)

    # ------------------------------------------------------------------ solve
    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray) -> BatchedSolution:
        """Solve the N agents' QPs.

        Parameters
        ----------
        q : array_like, shape (N, nz)
        l, u : array_like, shape (N, nc)

        Returns
        -------
        BatchedSolution
            Exact solutions (``z`` (N, nz), ``y`` (N, nc)) and per-agent status;
            an infeasible agent is flagged ``"infeasible"`` without affecting
            the others.
        """
        start = time.perf_counter()
        q, l, u = self._check(q, l, u)
        N = q.shape[0]
        if N != self._N:
            self.reset(N)
        if self._kernel is not None:
            return self._solve_kernel(q, l, u, start)
        lo, hi = self._merged_bounds(l, u)
        hi_t = hi + self.primal_tol
        lo_t = lo - self.primal_tol
        eq_all = lo == hi
        has_eq = bool(eq_all.any())
        status = np.full(N, SOLVED, dtype="<U17")
        method = np.zeros(N, dtype=np.int8)
        iters = np.zeros(N, dtype=np.int64)
        Z0 = -q @ self._Pinv
        CZ0 = Z0 @ self._CrT
        free = np.all((CZ0 <= hi_t) & (CZ0 >= lo_t), axis=1)
        Z = Z0
        Y = np.zeros((N, self.nc))
        self._act[free] = 0
        todo = np.flatnonzero(~free)
        stats = {"unconstrained": int(N - todo.size), "warm_hits": 0, "enumerated": 0, "rounds": 0}
        # Candidates: the previous active set, else the rows z0 violates.
        act = self._act[todo]
        cold = ~np.any(act, axis=1)
        if cold.any():
            c, t = CZ0[todo[cold]], todo[cold]
            act[cold] = (c > hi_t[t]).astype(np.int8) - (c < lo_t[t]).astype(np.int8)
        # Large active sets go straight to DAQP: its incremental factorisation beats fresh batched solves there.
        big = np.count_nonzero(act, axis=1) > self.max_batch_active
        direct = todo[big]
        todo, act = todo[~big], act[~big]
        solved_y = []
        for rnd in range(self.max_rounds):
            if not todo.size:
                break
            stats["rounds"] += 1
            ok, y, cz = self._kkt(act, CZ0[todo], lo_t[todo], hi_t[todo], lo[todo], hi[todo],
                                  eq_all[todo] if has_eq else None)  # fmt: skip
            iters[todo] += 1
            n_try = todo.size
            if ok.any():
                done = todo[ok]
                solved_y.append((done, y[ok]))
                self._act[done] = act[ok]
                method[done] = WARM_SET if rnd == 0 else ENUMERATED
                stats["warm_hits" if rnd == 0 else "enumerated"] += int(ok.sum())
                bad = ~ok
                todo, act, y, cz = todo[bad], act[bad], y[bad], cz[bad]
            if not todo.size or rnd + 1 == self.max_rounds:
                break
            if rnd > 0 and (n_try - todo.size) < self.min_yield * n_try:
                break  # enumeration has stopped paying for its round; DAQP finishes these agents
            nxt = self._next_sets(y, cz, lo[todo], hi[todo])
            keep = np.any(nxt != act, axis=1) & (np.count_nonzero(nxt, axis=1) <= self.max_batch_active)
            self._stall.append(todo[~keep])  # stalled rule or a large set: DAQP
            todo, act = todo[keep], nxt[keep]
        leftover = np.concatenate([direct, todo, *self._take_pending()])
        if solved_y:
            done = np.concatenate([d for d, _ in solved_y])
            yd = np.concatenate([y for _, y in solved_y])
            Z[done] -= yd @ self._CPinv
            Y[done] = self._scatter(yd, l[done], u[done], lo[done], hi[done])
        # DAQP for the rest, warm-started from the previous working set (in original row numbering).
        if leftover.size:
            model = self._daqp_model(q, l, u)
            prev = self._act[leftover]
            sense = np.zeros((leftover.size, self.nc), dtype=np.int32)
            sense[:, self._first] = np.where(prev > 0, 1, np.where(prev < 0, 3, 0))
            flags = np.full(leftover.size, -99, dtype=np.int64)  # -99: DAQP could not be set up (a failed member)
            for j, i in enumerate(leftover):
                if model is None:
                    Z[i], Y[i] = np.nan, np.nan
                    continue
                model.update(f=q[i], bupper=u[i], blower=l[i], sense=sense[j])
                x, _, flag, info = model.solve()
                flags[j] = flag
                iters[i] += info["iterations"]
                Z[i] = x
                Y[i] = info["lam"]
            method[leftover] = FALLBACK
            good = (flags == 1) | (flags == 2)
            if good.any():
                gi = leftover[good]
                self._act[gi] = np.sign(Y[gi] @ self._agg).astype(np.int8)
            if not good.all():
                bi, bf = leftover[~good], flags[~good]
                status[bi] = np.where(bf == -1, INFEASIBLE, np.where(bf == -4, MAX_ITER, FAILED))
                Z[bi] = np.nan
                Y[bi] = np.nan
        res = self._verify(q, l, u, Z, Y, status, method, stats)
        stats.update(fallbacks=len(leftover), infeasible=int(np.sum(status == INFEASIBLE)))
        return BatchedSolution(Z, Y, status, status == SOLVED, iters, method, time.perf_counter() - start, stats, res)

    def _verify(self, q, l, u, Z, Y, status, method, stats) -> np.ndarray:
        """Check the numpy engine's answers as the kernel's are checked (:func:`solvers.kernel.verify_batch`)."""
        names = list(kernel.STATUS_NAMES)
        code = np.array([names.index(str(s)) if str(s) in names else 3 for s in status], dtype=np.int64)
        work = np.sign(np.nan_to_num(Y)).astype(np.int8)
        cond = np.full(q.shape[0], self._cond)
        res, how = kernel.verify_batch(self.P, q, self.C, l, u, Z, Y, code, work, cond, self.primal_tol,
                                       verify.DUAL_TOL)  # fmt: skip
        status[:] = kernel.STATUS_NAMES[code]
        rec = np.flatnonzero(how) if how is not None else np.zeros(0, dtype=int)
        method[rec] = FALLBACK
        stats.update(recovered=int(rec.size), inaccurate=int(np.sum(code == 4)))
        return res

    def _solve_kernel(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, start: float) -> BatchedSolution:
        """All members in one call of the compiled kernel, warm-started from their working sets."""
        N = q.shape[0]
        Z = np.empty((N, self.nz))
        Y = np.empty((N, self.nc))
        code = np.empty(N, dtype=np.int64)
        iters = np.zeros(N, dtype=np.int64)
        warm = self._work.any(axis=1)
        q, l, u = np.ascontiguousarray(q), np.ascontiguousarray(l), np.ascontiguousarray(u)
        fast = self._kernel.solve_unchecked(q, l, u, self._work, Z, Y, code, iters)
        res, how = self._kernel.verify(q, l, u, Z, Y, code, self._work, fast)
        status = kernel.STATUS_NAMES[code].astype("<U17")
        found = code == 0
        active = self._work.any(axis=1)
        method = np.where(iters > 0, ENUMERATED, np.where(active & warm, WARM_SET, UNCONSTRAINED)).astype(np.int8)
        n_rec = 0
        if how is not None:
            rec = np.flatnonzero(how)
            method[rec] = FALLBACK
            n_rec = int(rec.size)
        stats = {
            "unconstrained": int(np.sum(found & (method == UNCONSTRAINED))),
            "warm_hits": int(np.sum(found & (method == WARM_SET))), "enumerated": int(np.sum(found & (iters > 0))),
            "rounds": 0, "fallbacks": n_rec, "infeasible": int(np.sum(code == 1)), "recovered": n_rec,
            "inaccurate": int(np.sum(code == 4)),
        }  # fmt: skip
        return BatchedSolution(Z, Y, status, found, iters, method, time.perf_counter() - start, stats, res)

    def _daqp_model(self, q: np.ndarray, l: np.ndarray, u: np.ndarray) -> Any:
        """Return the persistent DAQP model of the fallback (set up on first use), ``None`` if DAQP refuses ``P``.

        DAQP factorises ``P`` itself; on a Hessian it finds numerically singular its set-up fails
        (exit flag < 0): the members that need it are then failed, and get the second try of
        :func:`solvers.kernel.verify_batch`.
        """
        if self._model is None:
            import daqp

            model = daqp.Model()
            flag = model.setup(self.P, q[0], self.C, u[0], l[0])
            code = flag[0] if isinstance(flag, tuple) else flag
            if code is not None and int(code) < 0:
                self._model = False
            else:
                model.settings = {**DAQP_SETTINGS, **self._daqp_settings}
                self._model = model
        return self._model or None

    def _take_pending(self) -> list[np.ndarray]:
        out, self._stall = self._stall, []
        return out

    def _scatter(self, yr, l, u, lo, hi) -> np.ndarray:
        """Give each merged row's multiplier to the first original row at the binding bound."""
        y = yr[:, self._group]  # right for rows without duplicates
        if not self._dups:
            return y
        for g in {g for _, g in self._dups}:
            members = np.flatnonzero(self._group == g)
            yg = yr[:, g]
            y[:, members] = 0.0
            taken = yg == 0
            for i in members:
                give = ~taken & np.where(yg > 0, u[:, i] == hi[:, g], l[:, i] == lo[:, g])
                y[give, i] = yg[give]
                taken |= give
        return y


def _solve_spd_batch(S: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``S[i] x[i] = r[i]`` for symmetric positive (semi)definite ``S`` (n, k, k), ``r`` (n, k).

    Closed forms for k = 1, 2; batched LAPACK otherwise; if LAPACK meets an
    exactly singular system, Gaussian elimination without pivoting (stable
    for SPD matrices) vectorised over the n systems flags it.  Returns
    ``(x (n, k), singular (n,))``; a system is singular when a pivot falls
    below ``1e-12`` times its diagonal scale.
    """
    n, k = r.shape
    if k == 2:  # closed form
        a, b, d = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
        det = a * d - b * b
        singular = det <= 1e-12 * np.maximum(a * d, 1e-300)
        det = np.where(singular, 1.0, det)
        x = np.empty((n, 2))
        x[:, 0] = (d * r[:, 0] - b * r[:, 1]) / det
        x[:, 1] = (a * r[:, 1] - b * r[:, 0]) / det
        return x, singular
    if k == 1:
        piv = S[:, 0, 0]
        singular = piv <= 1e-12 * np.maximum(1.0, np.abs(piv))
        return r / np.where(singular, 1.0, piv)[:, None], singular
    try:  # measured: batched LAPACK beats vectorised elimination from k = 3 on
        return np.linalg.solve(S, r[..., None])[..., 0], np.zeros(n, dtype=bool)
    except np.linalg.LinAlgError:  # an exactly singular system in the batch: eliminate and flag it
        pass
    A = S.copy()
    b = r.copy()
    scale = np.maximum(np.abs(np.diagonal(A, axis1=1, axis2=2)).max(axis=1), 1e-300)
    singular = np.zeros(n, dtype=bool)
    pivots = np.empty((n, k))
    for j in range(k):
        piv = A[:, j, j]
        bad = piv <= 1e-12 * scale
        singular |= bad
        piv = np.where(bad, 1.0, piv)
        pivots[:, j] = piv
        if j + 1 < k:
            f = A[:, j + 1 :, j] / piv[:, None]
            A[:, j + 1 :, j + 1 :] -= f[:, :, None] * A[:, j, None, j + 1 :]
            b[:, j + 1 :] -= f * b[:, j, None]
    x = np.empty((n, k))
    for j in range(k - 1, -1, -1):
        acc = b[:, j]
        if j + 1 < k:
            acc = acc - np.einsum("ij,ij->i", A[:, j, j + 1 :], x[:, j + 1 :])
        x[:, j] = acc / pivots[:, j]
    return x, singular


class BatchedBackend:
    """:class:`BatchedQP` for one agent, behind the backend protocol.

    For one agent it is an active-set solver that first tries the
    unconstrained minimiser and the previous active set (one small dense
    solve each), then primal-dual active-set rounds, then DAQP.
    """

    name = "batched"

    def __init__(self, **settings: Any):
        self.settings = check_batched_settings(settings)
        if "daqp_settings" in self.settings:
            check("batched daqp_settings", self.settings["daqp_settings"], daqp_schema())
        self._bq: BatchedQP | None = None

    def setup(self, P: np.ndarray, C: np.ndarray) -> None:
        """Build the batched solver for ``P`` (nz, nz) and ``C`` (nc, nz)."""
        self._bq = BatchedQP(P, C, **self.settings)

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, warm: bool = True) -> Solution:
        """Solve one QP; ``warm=False`` forgets the previous active set."""
        if self._bq is None:
            raise RuntimeError("BatchedBackend.solve called before setup")
        if not warm:
            self._bq.reset(1)
        res = self._bq.solve(np.asarray(q, dtype=float)[None], np.asarray(l, dtype=float)[None],
                             np.asarray(u, dtype=float)[None])  # fmt: skip
        sol = res.solution(0)
        sol.solve_time = res.solve_time
        return sol


#: Backends of :class:`BatchedQP`: ``"auto"`` takes the compiled kernel when numba is available.
BACKENDS = ("auto", "kernel", "numpy")
#: Deprecated name of :data:`BACKENDS`.
ENGINES = BACKENDS

#: Settings of the ``batched`` backend (the keyword arguments of :class:`BatchedQP`).
BATCHED_SCHEMA = {
    "max_rounds": Setting("int", 0), "min_yield": Setting("float", 0.0, 1.0), "max_batch_active": Setting("int", 0),
    "primal_tol": Setting("float", 0.0, strict_low=True), "dual_tol": Setting("float", 0.0, strict_low=True),
    "daqp_settings": Setting("mapping"), "backend": Setting("str", choices=BACKENDS),
}  # fmt: skip


def check_batched_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """Check settings of the ``batched`` backend (:class:`BatchedQP`'s keywords) and return them.

    The deprecated key ``engine`` is accepted as ``backend``, with a ``DeprecationWarning``.
    """
    if "engine" in settings:
        warnings.warn("the 'batched' setting 'engine' is deprecated: use 'backend' (same values)", DeprecationWarning,
                      3)  # fmt: skip
        settings = dict(settings)
        settings.setdefault("backend", settings.pop("engine"))
    return check("batched", settings, BATCHED_SCHEMA)


register(BackendInfo("batched", BatchedBackend, ("daqp",), "", "partial enumeration over cached active sets + DAQP"))
