"""Backends ``"qpsolvers:<name>"``: every solver that qpsolvers wraps, behind the backend protocol.

The conversion of ``l <= Cz <= u`` to qpsolvers' ``G z <= h, A z = b`` is
prepared once in :meth:`QpsolversBackend.setup`; each solve only selects
cached row sets and fills ``h`` and ``b``.  Only the ``qpsolvers.solve_problem``
call is timed as ``solve_time``; ``extras["wall_time"]`` includes the
conversion.

Degenerate rows.  The condensed Delta-u QP contains identical rows: with
``Hu >= 1`` the first row of the ``du`` block and the first row of the ``u``
block are both ``e_1'`` (``u(k) = u(k-1) + du(k)``).  When both become active
the active constraints are linearly dependent and quadprog reports the
problem as inconsistent.  :func:`merge_rows` groups identical rows once, in
:meth:`QpsolversBackend.setup`, which also precomputes the index maps: each
solve gathers the tightest lower and upper bound of every group with one
indexed read (a padded group-by-row index table), fills ``h`` and ``b`` of the
cached row structure in preallocated arrays, and maps the group's multiplier
back to the row that holds the binding bound with the same table.  Rows with
``l == u`` become equalities (a pair of opposite active inequalities is
degenerate too).
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp

from .base import FAILED, INFEASIBLE, SOLVED, Solution, failed_solution, finalize
from .errors import SettingsError
from .registry import BackendInfo, register, register_resolver

PREFIX = "qpsolvers:"

#: Module each qpsolvers backend imports (used for the "installed" check).
MODULES: dict[str, str] = {
    "clarabel": "clarabel",
    "cvxopt": "cvxopt",
    "daqp": "daqp",
    "ecos": "ecos",
    "gurobi": "gurobipy",
    "highs": "highspy",
    "hpipm": "hpipm_python",
    "jaxopt_osqp": "jaxopt",
    "kvxopt": "kvxopt",
    "mosek": "mosek",
    "osqp": "osqp",
    "piqp": "piqp",
    "proxqp": "proxsuite",
    "qpalm": "qpalm",
    "qpax": "qpax",
    "qpoases": "qpoases",
    "qpswift": "qpSWIFT",
    "quadprog": "quadprog",
    "scs": "scs",
    "sip": "sip_python",
}


def tolerance_settings(solver: str, eps_abs: float, eps_rel: float = 0.0) -> dict[str, Any]:
    """Return qpsolvers keyword settings asking ``solver`` for residuals below ``eps_abs``.

    Parameters
    ----------
    solver : str
        qpsolvers name (``"osqp"``, ``"clarabel"``...).
    eps_abs, eps_rel : float
        Absolute and relative tolerance on primal residual, dual residual and
        duality gap (the qpbenchmark convention).

    Returns
    -------
    dict
        Settings for ``qpsolvers.solve_problem``; empty for solvers without
        tolerances (quadprog is a direct method).
    """
    table: dict[str, dict[str, Any]] = {
        "clarabel": {"tol_feas": eps_abs, "tol_gap_abs": eps_abs, "tol_gap_rel": eps_rel},
        "daqp": {"primal_tol": eps_abs, "dual_tol": eps_abs},
        "highs": {"dual_feasibility_tolerance": eps_abs, "primal_feasibility_tolerance": eps_abs},
        "osqp": {"eps_abs": eps_abs, "eps_rel": eps_rel, "polishing": True},
        "piqp": {
            "eps_abs": eps_abs,
            "eps_rel": eps_rel,
            "eps_duality_gap_abs": eps_abs,
            "eps_duality_gap_rel": eps_rel,
        },
        "proxqp": {
            "eps_abs": eps_abs,
            "eps_rel": eps_rel,
            "eps_duality_gap_abs": eps_abs,
            "eps_duality_gap_rel": eps_rel,
        },
        "scs": {"eps_abs": eps_abs, "eps_rel": eps_rel},
    }
    return dict(table.get(solver, {}))


def merge_rows(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Group identical rows of ``C``.

    Parameters
    ----------
    C : numpy.ndarray, shape (nc, nz)

    Returns
    -------
    unique : numpy.ndarray, shape (ng, nz)
        One representative row per group, in order of first appearance.
    group : numpy.ndarray of int, shape (nc,)
        ``group[i]`` is the index in ``unique`` of row ``i``.
    """
    if C.shape[0] == 0:
        return C.copy(), np.zeros(0, dtype=int)
    _, first, inverse = np.unique(C, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(first)  # renumber groups by first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    group = rank[inverse]
    return C[np.sort(first)], group


def _trial(solver: str, settings: dict[str, Any]) -> None:
    """Refuse settings the solver cannot honour, by one solve of a tiny QP (cached per solver and settings).

    qpsolvers forwards keyword settings to each solver, which reports an unknown
    or invalid one only when called; this makes that happen before any run.
    """
    for key, value in settings.items():
        if not isinstance(value, (bool, int, float, str)) or (isinstance(value, float) and not np.isfinite(value)):
            raise SettingsError(f"{PREFIX + solver!r} setting {key!r} must be a finite number, a bool or a string, "
                                f"got {value!r}")  # fmt: skip
    key = (solver, tuple(sorted((k, repr(v)) for k, v in settings.items())))
    if key in _TRIED:
        return
    import qpsolvers

    problem = qpsolvers.Problem(np.eye(1), np.array([1.0]), np.eye(1), np.array([2.0]))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = qpsolvers.solve_problem(problem, solver=solver, **settings)
    except Exception as exc:  # the solver's own message says which setting it refused
        raise SettingsError(f"{PREFIX + solver!r} refused the settings {settings}: {exc}") from None
    if not res.found or res.x is None or abs(float(res.x[0]) + 1.0) > 1e-3:
        raise SettingsError(f"{PREFIX + solver!r} with settings {settings} fails on a one-variable QP (x* = -1)")
    _TRIED.add(key)


_TRIED: set[tuple[str, tuple[tuple[str, str], ...]]] = set()


class QpsolversBackend:
    """One qpsolvers solver as a persistent workspace.

    qpsolvers builds a new solver object every call (no warm start across
    steps), so ``warm`` is ignored; the point of this backend is comparison
    and robustness, not speed in the loop.

    Parameters
    ----------
    solver : str
        qpsolvers name, e.g. ``"quadprog"``.
    **settings
        Solver keyword settings passed to ``qpsolvers.solve_problem``.
    """

    def __init__(self, solver: str, **settings: Any):
        self.solver = solver
        self.name = PREFIX + solver
        self.settings = {"verbose": False, **settings}
        _trial(solver, self.settings)
        self._P: Any = None
        self._sparse = False
        self._unique = np.zeros((0, 0))
        self._group = np.zeros(0, dtype=int)
        self._nc = 0
        self._table = np.zeros((0, 1), dtype=int)
        self._lext = np.zeros(1)
        self._hext = np.zeros(1)
        self._cache: dict[bytes, tuple[Any, ...]] = {}

    def setup(self, P: np.ndarray, C: np.ndarray) -> None:
        """Store ``P`` (nz, nz) and group the identical rows of ``C`` (nc, nz)."""
        import qpsolvers

        self._sparse = self.solver in qpsolvers.sparse_solvers and self.solver not in qpsolvers.dense_solvers
        P = np.ascontiguousarray(P, dtype=float)
        self._P = sp.csc_matrix(P) if self._sparse else P
        C = np.asarray(C, dtype=float)
        nc = self._nc = C.shape[0]
        self._unique, self._group = merge_rows(C)
        # Index table (ng, kmax): the rows of each group in order, padded with nc, the index of a neutral
        # entry (-inf for the lower bounds, +inf for the upper ones) in the extended bound buffers.
        ng = self._unique.shape[0]
        sizes = np.bincount(self._group, minlength=ng) if nc else np.zeros(0, dtype=int)
        table = np.full((ng, int(sizes.max(initial=1))), nc, dtype=np.intp)
        order = np.argsort(self._group, kind="stable")
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]) if ng else np.zeros(0, dtype=int)
        col = np.arange(nc) - np.repeat(starts, sizes)
        table[self._group[order], col] = order
        self._table = table
        self._single = table[:, 0] if table.shape[1] == 1 else None  # no identical rows: a plain gather
        self._lext = np.full(nc + 1, -np.inf)
        self._hext = np.full(nc + 1, np.inf)
        self._cache = {}

    def _structure(self, lo: np.ndarray, hi: np.ndarray) -> tuple[Any, ...]:
        """Return cached ``(G, A, up_rows, lo_rows, eq_rows, h, b)`` for the finiteness / equality pattern.

        ``h`` and ``b`` are the pattern's preallocated right-hand sides, filled by :meth:`solve`.
        """
        eq = lo == hi
        key = np.concatenate([np.isfinite(hi), np.isfinite(lo), eq]).tobytes()
        hit = self._cache.get(key)
        if hit is None:
            up, dn = np.isfinite(hi) & ~eq, np.isfinite(lo) & ~eq
            U = self._unique
            iu, il, ie = np.flatnonzero(up), np.flatnonzero(dn), np.flatnonzero(eq)
            G = np.vstack([U[iu], -U[il]]) if iu.size + il.size else None
            A = U[ie] if ie.size else None
            if self._sparse:
                G = None if G is None else sp.csc_matrix(G)
                A = None if A is None else sp.csc_matrix(A)
            hit = (G, A, iu, il, ie, np.empty(iu.size + il.size), np.empty(ie.size))
            self._cache[key] = hit
        return hit

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, warm: bool = True) -> Solution:
        """Solve for ``q`` (nz,), ``l``, ``u`` (nc,); ``warm`` is ignored."""
        import qpsolvers

        if self._P is None:
            raise RuntimeError("QpsolversBackend.solve called before setup")
        wall0 = time.perf_counter()
        nz, nc = self._P.shape[0], self._nc
        q = np.asarray(q, dtype=float)
        l = np.asarray(l, dtype=float)
        u = np.asarray(u, dtype=float)
        ng = self._unique.shape[0]
        lo, hi = self._group_bounds(l, u)
        if np.any(lo > hi):  # identical rows with disjoint bounds: infeasible without a solver call
            return failed_solution(nz, nc, INFEASIBLE, reason="identical constraint rows with disjoint bounds")
        G, A, iu, il, ie, h, b = self._structure(lo, hi)
        if G is not None:
            np.take(hi, iu, out=h[: iu.size])
            np.negative(lo[il], out=h[iu.size :])
        else:
            h = None
        if A is not None:
            np.take(lo, ie, out=b)
        else:
            b = None
        problem = qpsolvers.Problem(self._P, q, G, h, A, b)
        # The solvers' own warnings (OSQP's "maximum iterations reached" through qpsolvers) are kept with the
        # solution, not printed: the status and the caller's checks are what counts.
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            start = time.perf_counter()
            try:
                res = qpsolvers.solve_problem(problem, solver=self.solver, **self.settings)
            except Exception as exc:  # a solver that throws is a recorded failure, never a crash
                return failed_solution(nz, nc, FAILED, error=repr(exc), warnings=_outcome_warnings(said))
            elapsed = time.perf_counter() - start
        notes = _outcome_warnings(said)
        if not res.found or res.x is None:
            status = INFEASIBLE if _says_infeasible(res) else FAILED
            return failed_solution(nz, nc, status, solve_time=elapsed, **({"warnings": notes} if notes else {}))
        yg = np.zeros(ng)
        if G is not None and res.z is not None:
            zi = np.asarray(res.z, dtype=float)
            yg[iu] += zi[: iu.size]
            yg[il] -= zi[iu.size :]
        if A is not None and res.y is not None:
            yg[ie] += np.asarray(res.y, dtype=float)
        y = self._scatter_duals(yg, l, u, lo, hi)
        sol = Solution(
            z=np.array(res.x, dtype=float),
            y=y,
            status=SOLVED,
            iterations=0,
            solve_time=elapsed,
            extras={"wall_time": time.perf_counter() - wall0, **({"warnings": notes} if notes else {})},
        )
        return finalize(sol)

    def _group_bounds(self, l: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the tightest lower and upper bound (ng,) of every group of identical rows from ``l``, ``u`` (nc,)."""
        if self._single is not None:  # every group is one row: a plain gather
            return l[self._single], u[self._single]
        nc = self._nc
        self._lext[:nc] = l
        self._hext[:nc] = u
        return self._lext[self._table].max(axis=1), self._hext[self._table].min(axis=1)

    def _scatter_duals(
        self, yg: np.ndarray, l: np.ndarray, u: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> np.ndarray:
        """Give each group's multiplier to the first row holding the group's binding bound."""
        nc = self._nc
        y = np.zeros(nc)
        if nc == 0:
            return y
        if self._single is not None:
            y[self._single] = yg
            return y
        table = self._table
        ar = np.arange(table.shape[0])
        self._lext[:nc] = l
        self._hext[:nc] = u
        for side, ext, bound in ((yg > 0, self._hext, hi), (yg < 0, self._lext, lo)):
            # first row of each group (in row order) that holds the group's binding bound
            first = table[ar, np.argmax(ext[table] == bound[:, None], axis=1)]
            y[first[side]] = yg[side]
        return y


def _outcome_warnings(said: list[warnings.WarningMessage]) -> list[str]:
    """Return the messages of the solve's warnings about its outcome; warnings about an API are issued again."""
    notes = []
    for w in said:
        if issubclass(w.category, (DeprecationWarning, PendingDeprecationWarning, FutureWarning)):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        else:
            notes.append(str(w.message))
    return notes


def _says_infeasible(res: Any) -> bool:
    """Best-effort reading of an infeasibility verdict from a qpsolvers result's extras."""
    text = " ".join(str(v) for v in (res.extras or {}).values()).lower()
    return "infeas" in text or "inconsistent" in text


def _resolve(name: str) -> BackendInfo | None:
    if not name.startswith(PREFIX):
        return None
    solver = name[len(PREFIX) :]
    module = MODULES.get(solver, solver)

    def factory(**settings: Any) -> QpsolversBackend:
        return QpsolversBackend(solver, **settings)

    return BackendInfo(
        name, factory, ("qpsolvers", module), "solvers", f"{solver} through qpsolvers (cold, no warm start)"
    )


def names() -> list[str]:
    """Return ``"qpsolvers:<name>"`` for every solver qpsolvers reports as installed."""
    try:
        import qpsolvers
    except ImportError:
        return []
    return [PREFIX + s for s in sorted(qpsolvers.available_solvers)]


register_resolver(_resolve)
for _solver in MODULES:  # static entries so that ``solvers.available()`` lists the installed ones
    register(_resolve(PREFIX + _solver))  # type: ignore[arg-type]
