"""OSQP backend: set up once, then ``update(q, l, u)`` and warm-started ``solve``.

Defaults (measured on the recorded DMPC test sets, ``docs/benchmarks/``):
OSQP's own defaults (``eps = 1e-3``, no polishing) leave first-move errors of
1e-3..1 on the condensed QP, which is dense and ill-conditioned at long
horizons.  Tightening ``eps`` alone is slow (``eps = 1e-7`` doubles the median
iterations and still fails on Hp = 60).  The backend therefore runs OSQP at
``eps = 1e-5`` with polishing, and *checks* the result: when OSQP's polish
did not succeed, it solves the dense KKT system of the active set that OSQP's
multipliers indicate and accepts it only if the KKT conditions hold (to
1e-9); if they do not, it re-solves warm-started at ``fallback_eps`` and tries
again.  Accepted points are exact to rounding; ``extras["verified"]`` says
whether the returned point passed the check.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from scipy.linalg.lapack import dposv as _dposv

from .base import FAILED, INFEASIBLE, MAX_ITER, SOLVED, SOLVED_INACCURATE, Solution, failed_solution, finalize
from .registry import BackendInfo, register
from .settings import Setting, check, osqp_schema

#: Default settings of the ``osqp`` backend.
DEFAULT_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-5,
    "eps_rel": 1e-5,
    "eps_prim_inf": 1e-6,
    "eps_dual_inf": 1e-6,
    "max_iter": 20000,
    # OSQP 1.1 prints a line on every polish without active set (osqp/osqp#785); exact_polish repairs instead.
    "polishing": False,
    "polish_refine_iter": 5,
    "warm_starting": True,
    "verbose": False,
}

_STATUS = {
    1: SOLVED,
    2: SOLVED_INACCURATE,
    3: INFEASIBLE,
    4: INFEASIBLE,
    5: FAILED,
    6: FAILED,
    7: MAX_ITER,
    8: MAX_ITER,
}


class OSQPBackend:
    """Persistent OSQP workspace.

    OSQP 1.1 prints "Polishing not needed - no active set detected" on every
    solve without active constraints even with ``verbose=False``
    (osqp/osqp#785); that line is OSQP's, not an error.

    Parameters
    ----------
    exact_polish : bool, optional
        Verify and, when OSQP's polish failed, repair the solution by a dense
        KKT solve on OSQP's active set (default ``True``; ``False`` returns
        OSQP's answer untouched).
    fallback_eps : float, optional
        ``eps_abs = eps_rel`` of the warm-started re-solve when the first
        answer does not pass the KKT check.
    feasibility_tol : float, optional
        An answer that did not pass the KKT check and violates a bound by
        more than ``feasibility_tol (1 + |bound|)`` is a failure (``found`` is
        false, ``extras["bound_violation"]`` says by how much).
    **settings
        OSQP settings overriding :data:`DEFAULT_SETTINGS` (e.g. ``eps_abs``);
        unknown keys and values out of range raise :class:`~solvers.errors.SettingsError`.
    """

    name = "osqp"

    def __init__(self, exact_polish: bool = True, fallback_eps: float = 1e-8, feasibility_tol: float = 1e-6,
                 **settings: Any):  # fmt: skip
        self.settings = {**DEFAULT_SETTINGS, **check("osqp", settings, osqp_schema())}
        own = {"exact_polish": Setting("bool"), "fallback_eps": Setting("float", 0.0, strict_low=True),
               "feasibility_tol": Setting("float", 0.0, strict_low=True)}  # fmt: skip
        check("osqp", {"exact_polish": exact_polish, "fallback_eps": fallback_eps, "feasibility_tol": feasibility_tol},
              own)  # fmt: skip
        self.exact_polish = bool(exact_polish)
        self.fallback_eps = float(fallback_eps)
        self.feasibility_tol = float(feasibility_tol)
        self._warm_default = bool(self.settings.get("warm_starting", True))
        self._Pd: np.ndarray | None = None
        self._Cd: np.ndarray | None = None
        self._solver: Any = None
        self._P: sp.csc_matrix | None = None
        self._C: sp.csc_matrix | None = None

    def setup(self, P: np.ndarray, C: np.ndarray) -> None:
        """Store ``P`` (upper triangle, sparse) and ``C``; OSQP is set up on the first solve."""
        self._Pd = np.asarray(P, dtype=float)
        self._Cd = np.asarray(C, dtype=float)
        Pinv = scipy.linalg.cho_solve(scipy.linalg.cho_factor(self._Pd), np.eye(self._Pd.shape[0]))
        self._Pinv = 0.5 * (Pinv + Pinv.T)  # dense and small: one product beats a factor-solve call
        self._P = sp.csc_matrix(np.triu(self._Pd))
        self._C = sp.csc_matrix(self._Cd)
        self._solver = None
        self._build_repair_maps()

    def _build_repair_maps(self) -> None:
        """Precompute what the per-step repair needs: ``C P^-1``, ``C P^-1 C'`` and the groups of identical rows."""
        import osqp

        from .qpsolvers_backend import merge_rows

        Pinv, C = self._Pinv, self._Cd
        self._infty = float(osqp.constant("OSQP_INFTY"))
        self._CPinv = C @ Pinv  # (nc, nz); row i is (P^-1 c_i)'
        self._CdT = np.ascontiguousarray(C.T)
        S = self._CPinv @ C.T
        self._S = 0.5 * (S + S.T)  # (nc, nc): the range-space KKT matrix of any active set is a block of it
        _, group = merge_rows(C)
        self._group = group

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, warm: bool = True) -> Solution:
        """Update the vectors of the workspace and solve.

        Hot path (a warm-started step after the first, ``exact_polish``): one
        ``update`` and one ``solve`` of the OSQP object (which clips the
        bounds at ``OSQP_INFTY`` itself), then :meth:`_fast_repair`; when that
        returns a verified point it is the answer, otherwise the general
        handling below decides (null-space repair, tighter re-solve, bound
        check), exactly as without the hot path.
        """
        solver = self._solver
        if solver is None or not (warm and self._warm_default and self.exact_polish):
            return self._solve_general(q, l, u, warm)
        start = time.perf_counter()
        q = np.asarray(q, dtype=float)
        l = np.asarray(l, dtype=float)
        u = np.asarray(u, dtype=float)
        tried = False
        try:
            solver.update(q=q, l=l, u=u)
            res = solver.solve(raise_error=False)
            info = res.info
            sv = info.status_val
            if (sv == 1 or sv == 2) and info.status_polish not in (1, 2):
                tried = True
                fast = self._fast_repair(q, l, u, res.x, res.y)
                if fast is not None:
                    extras = {"osqp_status": info.status, "wall_time": time.perf_counter() - start, "verified": True}
                    return Solution(fast[0], fast[1], _STATUS[sv], int(info.iter),
                                    float(info.solve_time + info.polish_time), True, extras)  # fmt: skip
        except Exception as exc:  # a solver that throws is a recorded failure, never a crash
            nz, nc = self._Pd.shape[0], self._Cd.shape[0]  # type: ignore[union-attr]
            return failed_solution(nz, nc, FAILED, error=repr(exc))
        l = np.maximum(l, -self._infty)
        u = np.minimum(u, self._infty)
        return self._conclude(q, l, u, res, start, fast_tried=tried)

    def _solve_general(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, warm: bool) -> Solution:
        """Set up (first call) or update, solve, and conclude with the general handling."""
        import osqp

        if self._P is None or self._C is None:
            raise RuntimeError("OSQPBackend.solve called before setup")
        nz, nc = self._P.shape[0], self._C.shape[0]
        q = np.asarray(q, dtype=float)
        l = np.maximum(np.asarray(l, dtype=float), -self._infty)
        u = np.minimum(np.asarray(u, dtype=float), self._infty)
        start = time.perf_counter()
        try:
            if self._solver is None:
                self._solver = osqp.OSQP()
                self._solver.setup(self._P, q, self._C, l, u, **self.settings)
            else:
                self._solver.update(q=q, l=l, u=u)
                if not (warm and self._warm_default):
                    self._solver.warm_start(x=np.zeros(nz), y=np.zeros(nc))
            res = self._solver.solve(raise_error=False)
        except Exception as exc:  # a solver that throws is a recorded failure, never a crash
            return failed_solution(nz, nc, FAILED, error=repr(exc))
        return self._conclude(q, l, u, res, start, fast_tried=False)

    def _conclude(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, res: Any, start: float,
                  fast_tried: bool) -> Solution:  # fmt: skip
        """Check / repair OSQP's result ``res`` for ``q`` (nz,), clipped ``l``, ``u`` (nc,) and return the solution.

        ``fast_tried``: :meth:`_fast_repair` already refused this result (the repair goes straight to
        the null-space method).
        """
        nz, nc = self._P.shape[0], self._C.shape[0]  # type: ignore[union-attr]
        repair = self._kkt_polish if fast_tried else self._repair
        try:
            x, y, iters, t_in = res.x, res.y, int(res.info.iter), res.info.solve_time + res.info.polish_time
            verified = None
            if self.exact_polish and int(res.info.status_val) in (1, 2):
                qv = q
                x, y, verified = self._check_or_polish(qv, l, u, res.x, res.y, int(res.info.status_polish), repair)
                if not verified:  # tighten, re-solve warm-started, check again
                    tight = self.fallback_eps
                    self._solver.update_settings(eps_abs=tight, eps_rel=tight)
                    res = self._solver.solve(raise_error=False)
                    self._solver.update_settings(eps_abs=self.settings["eps_abs"], eps_rel=self.settings["eps_rel"])
                    iters += int(res.info.iter)
                    t_in += res.info.solve_time + res.info.polish_time
                    x, y = res.x, res.y
                    if int(res.info.status_val) in (1, 2):
                        x, y, verified = self._check_or_polish(qv, l, u, res.x, res.y, int(res.info.status_polish))
            if self.exact_polish and int(res.info.status_val) == 7:
                # Iteration limit: OSQP's iterate often already identifies the active set; a verified
                # KKT point is the exact optimum, whatever the ADMM residuals say.
                x, y, verified = self._repair(q, l, u, res.x, res.y)
        except Exception as exc:  # a solver that throws is a recorded failure, never a crash
            return failed_solution(nz, nc, FAILED, error=repr(exc))
        wall = time.perf_counter() - start
        status = _STATUS.get(int(res.info.status_val), FAILED)
        if verified and status == MAX_ITER:
            status = SOLVED
        extras: dict[str, Any] = {"osqp_status": res.info.status, "wall_time": wall, "verified": verified}
        if status == INFEASIBLE and res.prim_inf_cert is not None:
            extras["certificate"] = np.array(res.prim_inf_cert)
        if status in (SOLVED, SOLVED_INACCURATE) and not verified and x is not None:
            # An answer that was not verified must at least respect the hard bounds.
            cz = self._Cd @ np.asarray(x, dtype=float)
            viol = float(np.max(np.maximum(np.maximum(l - cz, cz - u), 0.0) / (1.0 + np.minimum(np.abs(l), np.abs(u))),
                                initial=0.0))  # fmt: skip
            if not viol <= self.feasibility_tol:
                extras["bound_violation"] = viol
                status = FAILED
        sol = Solution(
            z=np.array(x, dtype=float),
            y=np.array(y, dtype=float),
            status=status,
            iterations=iters,
            solve_time=float(t_in),
            extras=extras,
        )
        return finalize(sol)

    def _check_or_polish(
        self,
        q: np.ndarray,
        l: np.ndarray,
        u: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        polish: int,
        repair: Any = None,
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """Accept OSQP's successful polish; otherwise repair by an exact solve on OSQP's active set.

        ``polish`` is OSQP's ``status_polish``: 1 success, 2 no active set
        (the unconstrained minimiser is tried), 0 / -1 not performed / failed.
        ``repair`` (default :meth:`_repair`) computes the exact point otherwise.
        """
        if polish == 1 and self._kkt_ok(q, l, u, x, y):  # OSQP can report a bad polish as successful
            return x, y, True
        if polish == 2:
            z = -(self._Pinv @ q)
            cz = self._Cd @ z
            tol = 1e-9 * (1.0 + np.abs(cz))
            if np.all(cz <= u + tol) and np.all(cz >= l - tol):
                return z, np.zeros_like(y), True
        return (repair or self._repair)(q, l, u, x, y)

    def _repair(
        self, q: np.ndarray, l: np.ndarray, u: np.ndarray, x: np.ndarray, y: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """Exact point on the active set OSQP's ``(x, y)`` indicate: :meth:`_fast_repair`, else :meth:`_kkt_polish`."""
        if x is not None and y is not None:
            fast = self._fast_repair(q, l, u, x, y)
            if fast is not None:
                return fast[0], fast[1], True
        return self._kkt_polish(q, l, u, x, y)

    def _fast_repair(
        self, q: np.ndarray, l: np.ndarray, u: np.ndarray, x: np.ndarray, y: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Return the verified KKT point ``(z (nz,), y (nc,))`` of the active set OSQP's ``y`` shows, or ``None``.

        Rows whose multiplier is clearly non-zero (``|y_i| > 1e-7 max(1, |y|)``)
        are held at the bound their sign says.  With ``g = q + C'y`` the point
        is ``z = -P^-1 g`` and the multipliers of the active rows ``A`` solve
        ``(A P^-1 A') t = (A P^-1) q + b``, ``y_A = -t``; the matrices are blocks
        of ``C P^-1 C'`` and ``C P^-1``, precomputed at setup, and the small
        system is solved by one Cholesky factorisation (LAPACK ``dposv``).

        The point is returned only when it is the optimum to 1e-9: finite,
        stationary (``|Pz + g| <= 1e-9 (1 + |q|)``), feasible and on the bound of
        every active row (``1e-9 (1 + |Cz|)`` per row), with multipliers of the
        bound's sign: the KKT conditions of the strictly convex QP, the same
        acceptance as :meth:`_kkt_ok` plus the signs.  ``None`` (a singular
        block, identical rows both active, rounding when ``q`` is huge, an
        active set OSQP has not found yet) leaves the decision to
        :meth:`_kkt_polish`.  Identical active rows with the same bound are
        kept once (the first carries the multiplier); identical rows active
        at different bounds also go to :meth:`_kkt_polish`.
        """
        nc = y.shape[0]
        ay = np.abs(y)
        ymax = float(ay.max()) if nc else 0.0
        ymax = 1.0 if ymax < 1.0 else ymax
        rows = np.flatnonzero(ay > 1e-7 * ymax)
        k = rows.size
        if k:
            yr = y[rows]
            upper = yr > 0
            b = np.where(upper, u[rows], l[rows])
            groups = self._group[rows].tolist()
            if len(set(groups)) < k:
                # Identical rows active at the same bound (a u and a du box on the first move): keep the first,
                # it carries their summed multiplier (as _kkt_polish does).
                keep = _first_of_pairs(groups, b.tolist())
                if keep is None:
                    return None
                rows, upper, b = rows[keep], upper[keep], b[keep]
            _, t, info = _dposv(self._S[rows[:, None], rows], self._CPinv[rows] @ q + b)
            if info != 0:
                return None
            if not np.all(np.where(upper, -t, t) >= -1e-9 * ymax):  # multipliers y_A = -t of the bound's sign
                return None
            yy = np.zeros(nc)
            yy[rows] = -t
            g = q + self._CdT @ yy
        else:
            yy = np.zeros(nc)
            g = q
        z = -(self._Pinv @ g)
        if not math.isfinite(z.dot(z)):
            return None
        r = self._Pd @ z + g
        if not float(np.abs(r).max()) <= 1e-9 * (1.0 + float(np.abs(q).max())):
            return None
        cz = self._Cd @ z
        tol = 1e-9 * (1.0 + np.abs(cz))
        if not np.all(np.maximum(cz - u, l - cz) <= tol):
            return None
        if rows.size and not np.all(np.abs(cz[rows] - b) <= tol[rows]):
            return None
        return z, yy

    def _kkt_ok(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, x: np.ndarray, y: np.ndarray) -> bool:
        """Whether ``(x, y)`` is primal feasible, stationary to 1e-9 (relative) and complementary.

        Complementarity is checked in absolute terms on the rows whose
        multiplier is clearly non-zero: such a row must sit on its bound to
        1e-9 (relative to the bound).  A relative stationarity test alone
        accepts wrong points when ``q`` is huge (a state of 1e12 gives an
        ``eps``-accurate OSQP answer 1.7e-5 away from an active bound).
        """
        cz = self._Cd @ x
        tol = 1e-9 * (1.0 + np.abs(cz))
        if not (np.all(cz <= u + tol) and np.all(cz >= l - tol)):
            return False
        r = self._Pd @ x + q + self._Cd.T @ y
        if not np.max(np.abs(r), initial=0.0) <= 1e-9 * (1.0 + np.max(np.abs(q), initial=0.0)):
            return False
        ymax = max(1.0, float(np.max(np.abs(y), initial=0.0)))
        on_u = y > 1e-7 * ymax
        on_l = y < -1e-7 * ymax
        return bool(np.all(np.abs(cz - u)[on_u] <= 1e-9 * (1.0 + np.abs(u[on_u])))
                    and np.all(np.abs(cz - l)[on_l] <= 1e-9 * (1.0 + np.abs(l[on_l]))))  # fmt: skip

    def _kkt_polish(
        self, q: np.ndarray, l: np.ndarray, u: np.ndarray, x: np.ndarray, y: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """Solve the KKT system of the active set OSQP's ``y`` (nc,) indicates; return ``(z, y, verified)``.

        Rows count as active when their multiplier is clearly non-zero and
        ``Cz`` is near the bound.  The candidate is accepted only when it is
        primal feasible and its multipliers have the right signs.
        """
        P, C = self._Pd, self._Cd
        ymax = max(1.0, float(np.max(np.abs(y)))) if y.size else 1.0
        cz = C @ x
        near_u = np.abs(cz - u) <= 1e-4 * (1.0 + np.abs(u))
        near_l = np.abs(cz - l) <= 1e-4 * (1.0 + np.abs(l))
        up = (y > 1e-7 * ymax) & near_u
        lo = (y < -1e-7 * ymax) & near_l & ~up
        rows = np.flatnonzero(up | lo)
        b = np.where(up[rows], u[rows], l[rows])
        # Identical active rows with the same bound (a u box and a du box on the first move, say) make the
        # KKT matrix singular: keep one of each; it carries their summed multiplier.
        _, keep = np.unique(np.column_stack([C[rows], b]), axis=0, return_index=True)
        keep = np.sort(keep)
        rows, b = rows[keep], b[keep]
        try:
            z, lam = _equality_qp(P, q, C[rows], b)
        except np.linalg.LinAlgError:
            return x, y, False
        czz = C @ z
        ok = bool(np.all(czz <= u + 1e-9 * (1.0 + np.abs(czz))) and np.all(czz >= l - 1e-9 * (1.0 + np.abs(czz))))
        ok = ok and bool(np.all(np.where(up[rows], lam, -lam) >= -1e-9 * ymax)) and bool(np.all(np.isfinite(z)))
        if not ok:
            return x, y, False
        yy = np.zeros_like(y)
        yy[rows] = lam
        return z, yy, True


def _first_of_pairs(groups: list[int], bounds: list[float]) -> list[int] | None:
    """Return the position of the first row of each group of identical rows; ``None`` if a group has two bounds."""
    seen: dict[int, float] = {}
    keep = []
    for k, (g, b) in enumerate(zip(groups, bounds)):
        if g not in seen:
            seen[g] = b
            keep.append(k)
        elif seen[g] != b:
            return None
    return keep


def _equality_qp(P: np.ndarray, q: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``min 0.5 z'Pz + q'z s.t. A z = b`` by the null-space method; return ``(z, multipliers)``.

    The part of ``z`` the constraints fix is computed from ``b`` alone (``A = (QR)'``),
    so an answer pinned by active bounds stays exact to rounding even when ``q`` is
    huge (a full KKT solve loses ``|q| eps cond`` there).
    """
    nz, k = P.shape[0], A.shape[0]
    if k == 0:
        return -scipy.linalg.solve(P, q, assume_a="pos"), np.zeros(0)
    if k > nz:
        raise np.linalg.LinAlgError("more active rows than variables")
    Qf, R = np.linalg.qr(A.T, mode="complete")
    R = R[:k]
    if np.min(np.abs(np.diag(R)), initial=np.inf) <= 1e-12 * max(1.0, float(np.max(np.abs(R)))):
        raise np.linalg.LinAlgError("dependent active rows")
    Q1, N = Qf[:, :k], Qf[:, k:]
    zp = Q1 @ scipy.linalg.solve_triangular(R, b, trans="T")
    z = zp
    if N.shape[1]:
        z = zp - N @ np.linalg.solve(N.T @ P @ N, N.T @ (P @ zp + q))
    lam = scipy.linalg.solve_triangular(R, Q1.T @ (-(P @ z + q)))
    return z, lam


register(BackendInfo("osqp", OSQPBackend, ("osqp",), "", "OSQP (ADMM), native, set up once, warm-started"))
