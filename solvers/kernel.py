"""Compiled fleet kernel: a warm-started dual active-set solver for many small dense QPs in one call.

Every member ``i`` of a fleet solves ``min 0.5 z'H_i z + f_i'z  s.t.  lo_i <= A_i z <= hi_i``
with ``H`` and ``A`` either shared by the whole fleet (the linear MPC fleets: one
:class:`~dmpc.controllers.mpc.CondensedMPC`, :class:`~solvers.batched.BatchedQP`)
or given per member (the RTI QPs of a fleet of unicycles).  The loop over the
members runs in compiled code (numba, ``nopython`` mode, cached on disk), with
no Python-level call per member.

The method is the dual active-set method of Goldfarb and Idnani (Math.
Programming 27, 1983), in the form DAQP uses (Arnstroem, Bemporad and Axehill,
IEEE TAC 2022): the QP is a least-distance problem in ``v = L'(z - z0)``
(``H = L L'``, ``z0 = -H^{-1} f``), whose dual is a non-negative least-squares
problem on the Gram matrix ``K = A H^{-1} A'`` of the constraint rows.  Each
member starts from its previous working set (``working``), removes the rows
whose multipliers turn negative, adds the most violated row, and steps along
the dependency direction when a new row is linearly dependent on the working
set (no dependent row ever enters it, so every small system is positive
definite).  A dependency direction with no positive component proves the
member's QP infeasible; it is flagged alone.

Exactness: at exit, ``H z + f + A'y = 0`` holds by construction, every
multiplier has the sign of its bound, and every row satisfies
``lo - primal_tol <= A z <= hi + primal_tol``: the KKT conditions of a strictly
convex QP, so ``z`` is its unique solution (what DAQP returns, up to
rounding).  :func:`kkt_residuals` measures the three conditions independently
of the kernel.

Without numba, :func:`solve_batch` solves each member with DAQP (same answers,
one Python call per member).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import numpy as np

from .errors import QPError

try:  # numba is a core dependency; the DAQP loop below stands in where it does not install
    if os.environ.get("DMPC_NO_NUMBA"):
        raise ImportError("disabled by DMPC_NO_NUMBA")
    from numba import njit
except ImportError:  # pragma: no cover - exercised by the tests through the flag below
    njit = None

#: Whether the compiled kernel is available (False without numba, or with ``DMPC_NO_NUMBA`` set).
AVAILABLE = njit is not None

#: Status codes of the kernel, as :data:`solvers.base.STATUSES` strings.
_SOLVED, _INFEASIBLE, _MAX_ITER, _FAILED = 0, 1, 2, 3
STATUS_NAMES = np.array(["solved", "infeasible", "max_iter", "failed"])

__all__ = ["AVAILABLE", "KernelSolution", "SharedKernel", "kkt_residuals", "solve_batch"]


@dataclass
class KernelSolution:
    """Result of :func:`solve_batch` / :meth:`SharedKernel.solve` for N members.

    Attributes
    ----------
    z : numpy.ndarray, shape (N, n)
        Primal solutions (NaN rows where none was found).
    y : numpy.ndarray, shape (N, m)
        Multipliers, OSQP convention (positive on active upper bounds, negative on lower ones).
    status : numpy.ndarray of str, shape (N,)
        ``"solved"``, ``"infeasible"``, ``"max_iter"`` or ``"failed"`` per member.
    found : numpy.ndarray of bool, shape (N,)
    iterations : numpy.ndarray of int, shape (N,)
        Working-set changes per member (0: the warm set, or the unconstrained minimiser, was optimal).
    working : numpy.ndarray of int8, shape (N, m)
        Final working set (+1 upper bound active, -1 lower, 0 inactive): the warm start of the next call.
    solve_time : float
        Wall time of the whole call in seconds (every wrapper included).
    engine : str
        ``"numba"`` (the compiled kernel) or ``"daqp-loop"`` (the fallback).
    stats : dict
        ``{"solved", "infeasible", "max_iter", "failed", "warm_hits"}`` counts.
    """

    z: np.ndarray
    y: np.ndarray
    status: np.ndarray
    found: np.ndarray
    iterations: np.ndarray
    working: np.ndarray
    solve_time: float
    engine: str
    stats: dict[str, int] = field(default_factory=dict)


# ---------------------------------------------------------------------------- the compiled core
def _chol_solve(R, k, rhs, out):  # pragma: no cover - compiled
    """Solve ``(R R') out = rhs`` with the lower Cholesky factor ``R[:k, :k]``."""
    for a in range(k):
        s = rhs[a]
        for b in range(a):
            s -= R[a, b] * out[b]
        out[a] = s / R[a, a]
    for a in range(k - 1, -1, -1):
        s = out[a]
        for b in range(a + 1, k):
            s -= R[b, a] * out[b]
        out[a] = s / R[a, a]


def _chol(G, k, R, start):  # pragma: no cover - compiled
    """Write the lower Cholesky factor of ``G[:k, :k]`` into ``R`` from row ``start`` on; False on a pivot <= 0.

    Rows above ``start`` are kept: they do not change when entries at or after ``start`` leave the working set.
    """
    for a in range(start, k):
        for b in range(a + 1):
            s = G[a, b]
            for c in range(b):
                s -= R[a, c] * R[b, c]
            if a == b:
                if s <= 0.0:
                    return False
                R[a, a] = np.sqrt(s)
            else:
                R[a, b] = s / R[b, b]
    return True


def _forward(R, k, g, r):  # pragma: no cover - compiled
    """Solve ``R[:k, :k] r = g`` (forward substitution); return ``r . r``."""
    rr = 0.0
    for a in range(k):
        s = g[a]
        for b in range(a):
            s -= R[a, b] * r[b]
        r[a] = s / R[a, a]
        rr += r[a] * r[a]
    return rr


def _backward(R, k, r, t):  # pragma: no cover - compiled
    """Solve ``R[:k, :k]' t = r`` (back substitution)."""
    for a in range(k - 1, -1, -1):
        s = r[a]
        for b in range(a + 1, k):
            s -= R[b, a] * t[b]
        t[a] = s / R[a, a]


def _append(W, S, lam, G, R, k, j, s, new_lam, g, gpp, r, delta, factor):  # pragma: no cover - compiled
    """Append row ``j`` with sign ``s`` as working-set entry ``k`` (and its Cholesky row when ``factor``)."""
    W[k] = j
    S[k] = s
    lam[k] = new_lam
    for a in range(k):
        G[k, a] = g[a]
        G[a, k] = g[a]
    G[k, k] = gpp
    if factor:
        for a in range(k):
            R[k, a] = r[a]
        R[k, k] = np.sqrt(delta)


def _solve_member(Kc, have, lazy, L, A, Az0, lo, hi, work, lam_row, primal_tol, dep_tol, max_iter,
                  W, S, lam, lstar, G, R, g, t, Az, col):  # pragma: no cover - compiled  # fmt: skip
    """Dual active-set iterations of one member; returns ``(status, iterations, working-set size)``.

    ``Kc[j]`` is row ``j`` of the symmetric ``K = A H^-1 A'`` (computed on demand when ``lazy``, from
    the Cholesky factor ``L`` of ``H`` and ``A``).  ``work`` (m,) holds the warm working set on entry and
    the final one on exit; ``lam_row`` (m,) receives the multipliers (OSQP convention).  ``R`` is the
    Cholesky factor of the working set's Gram matrix ``G``: extended by one row when a row is added,
    recomputed after a removal.
    """
    m = Az0.shape[0]
    n = L.shape[0]
    k = 0
    # Warm start: the previous working set, each row entering only if independent of those before it.
    for j in range(m):
        s = work[j]
        work[j] = 0
        if s == 0 or k >= n:
            continue
        bnd = hi[j] if s > 0 else lo[j]
        if not np.isfinite(bnd):
            continue
        if lazy and not have[j]:
            _column(Kc, have, L, A, j, col)
        for a in range(k):
            g[a] = S[a] * s * Kc[j, W[a]]
        gpp = Kc[j, j]
        delta = gpp - _forward(R, k, g, t)
        if delta <= dep_tol * max(gpp, 1e-300):
            continue
        _append(W, S, lam, G, R, k, j, s, 0.0, g, gpp, t, delta, True)
        k += 1
    it = 0
    status = _MAX_ITER
    dirty = k  # rows of R from this one on are out of date (k: none)
    while it <= max_iter:
        # 1. The multipliers of the working set: G_W lam* = -d_W, d = s (bound - A z0).
        if k > 0:
            if dirty < k:
                if not _chol(G, k, R, dirty):
                    status = _FAILED
                    break
            dirty = k
            for a in range(k):
                j = W[a]
                bnd = hi[j] if S[a] > 0 else lo[j]
                g[a] = -S[a] * (bnd - Az0[j])
            _chol_solve(R, k, g, lstar)
            # 2. A negative multiplier: step towards lam* until the first one reaches zero, drop it.
            alpha = 1.0
            block = -1
            for a in range(k):
                if lstar[a] < 0.0:
                    r = lam[a] / (lam[a] - lstar[a])
                    if r < alpha:
                        alpha = r
                        block = a
            if block >= 0:
                for a in range(k):
                    lam[a] += alpha * (lstar[a] - lam[a])
                _remove(W, S, lam, G, k, block)
                k -= 1
                dirty = min(dirty, block)
                it += 1
                continue
            for a in range(k):
                lam[a] = lstar[a]
        # 3. The primal point of the working set, and its most violated row.
        for j in range(m):
            Az[j] = Az0[j]
        for a in range(k):
            c = S[a] * lam[a]
            j = W[a]
            for r in range(m):  # K is symmetric: row j (contiguous) is column j
                Az[r] -= Kc[j, r] * c
        worst = primal_tol
        p = -1
        sp = 0
        for j in range(m):
            v = Az[j] - hi[j]
            if v > worst:
                worst, p, sp = v, j, 1
            v = lo[j] - Az[j]
            if v > worst:
                worst, p, sp = v, j, -1
        if p < 0:
            status = _SOLVED
            break
        # 4. Add row p; if it depends on the working set, step along the dependency direction first.
        if lazy and not have[p]:
            _column(Kc, have, L, A, p, col)
        for a in range(k):
            g[a] = S[a] * sp * Kc[p, W[a]]
        gpp = Kc[p, p]
        rr = _forward(R, k, g, lstar)  # R is current here (refactored in step 1)
        delta = gpp - rr
        if k >= n or delta <= dep_tol * max(gpp, 1e-300):
            _backward(R, k, lstar, t)  # t = G_W^-1 g: row p = sum_a t_a (rows of W), in signed form
            alpha = np.inf
            block = -1
            tmax = 1.0
            for a in range(k):
                tmax = max(tmax, abs(t[a]))
            for a in range(k):
                if t[a] > 1e-12 * tmax:  # rounding noise on a zero coefficient is not a direction
                    r = lam[a] / t[a]
                    if r < alpha:
                        alpha = r
                        block = a
            if block < 0:
                status = _INFEASIBLE
                break
            for a in range(k):
                lam[a] -= alpha * t[a]
            _remove(W, S, lam, G, k, block)
            k -= 1
            for a in range(k):
                g[a] = S[a] * sp * Kc[p, W[a]]
            _append(W, S, lam, G, R, k, p, sp, alpha, g, gpp, lstar, 0.0, False)
            dirty = min(dirty, block)
        else:
            _append(W, S, lam, G, R, k, p, sp, 0.0, g, gpp, lstar, delta, True)
        k += 1
        it += 1
    for j in range(m):
        lam_row[j] = 0.0
    for a in range(k):
        lam_row[W[a]] += S[a] * lam[a]
        if status == _SOLVED:
            work[W[a]] = S[a]
    return status, it, k


def _remove(W, S, lam, G, k, b):  # pragma: no cover - compiled
    """Remove working-set entry ``b`` of ``k`` (rows and columns of ``G`` shift up)."""
    for a in range(b, k - 1):
        W[a] = W[a + 1]
        S[a] = S[a + 1]
        lam[a] = lam[a + 1]
    for a in range(b, k - 1):
        for c in range(k):
            G[a, c] = G[a + 1, c]
    for c in range(b, k - 1):
        for a in range(k - 1):
            G[a, c] = G[a, c + 1]


def _column(Kc, have, L, A, j, col):  # pragma: no cover - compiled
    """Row ``j`` of ``K = A H^-1 A'`` (= column ``j``) from the Cholesky factor ``L`` of ``H``: ``A (H^-1 a_j)``."""
    n = L.shape[0]
    _chol_solve(L, n, A[j], col)
    _matvec(A, col, Kc[j])  # stored as row j: the on-demand K holds valid rows, read as columns by symmetry
    have[j] = True


def _matvec(A, x, out):  # pragma: no cover - compiled
    """``out = A x`` for ``A`` (m, n)."""
    for r in range(A.shape[0]):
        s = 0.0
        for a in range(A.shape[1]):
            s += A[r, a] * x[a]
        out[r] = s


def _scratch(n, m):  # pragma: no cover - compiled
    """Work arrays of one member, reused across members: working set, multipliers, Gram matrix and factor."""
    W = np.empty(n + 1, dtype=np.int64)
    S = np.empty(n + 1, dtype=np.int8)
    G = np.empty((n + 1, n + 1))
    R = np.zeros((n + 1, n + 1))
    vecs = np.empty((4, n + 1))  # lam, lstar, g, t
    return W, S, G, R, vecs[0], vecs[1], vecs[2], vecs[3], np.empty(m), np.empty(n), np.empty(n), np.empty(m)


def _record(st, it, status, iters, Z, Y, work, i):  # pragma: no cover - compiled
    """Store member ``i``'s status and iteration count; mark it unsolved unless solved; return whether solved."""
    status[i] = st
    iters[i] = it
    if st != _SOLVED:
        _fail(Z, Y, work, i)
        return False
    return True


def _fail(Z, Y, work, i):  # pragma: no cover - compiled
    """Mark member ``i`` unsolved: NaN solution and multipliers, empty working set."""
    Z[i, :] = np.nan
    Y[i, :] = np.nan
    work[i, :] = 0


def _shared_batch(Hinv, AHi, K, A, f, lo, hi, work, Z, Y, status, iters, primal_tol, dep_tol,
                  max_iter):  # pragma: no cover  # fmt: skip
    """Members sharing ``H`` (with ``Hinv``, ``AHi = A H^-1`` (m, n), ``K = A H^-1 A'`` precomputed)."""
    N, n = f.shape
    m = A.shape[0]
    have = np.ones(m, dtype=np.bool_)
    L = np.eye(n)
    W, S, G, R, lam, lstar, g, t, Az, col, z0, Az0 = _scratch(n, m)
    for i in range(N):
        for a in range(n):
            s = 0.0
            for b in range(n):
                s -= Hinv[a, b] * f[i, b]
            z0[a] = s
        _matvec(A, z0, Az0)
        st, it, k = _solve_member(K, have, False, L, A, Az0, lo[i], hi[i], work[i], Y[i], primal_tol, dep_tol,
                                  max_iter, W, S, lam, lstar, G, R, g, t, Az, col)  # fmt: skip
        if not _record(st, it, status, iters, Z, Y, work, i):
            continue
        for a in range(n):  # z = z0 - H^-1 A_W' y_W (the rows of AHi = A H^-1 are contiguous)
            Z[i, a] = z0[a]
        for b in range(k):
            j = W[b]
            c = Y[i, j]
            for a in range(n):
                Z[i, a] -= AHi[j, a] * c


def _member_batch(H, A, f, lo, hi, work, Z, Y, status, iters, primal_tol, dep_tol, max_iter):  # pragma: no cover
    """Members with their own ``H[i]`` and ``A[i]`` (rows of ``K`` computed on demand).

    ``H`` (N or 1, n, n) and ``A`` (N or 1, m, n): a leading size of 1 is shared by every member (no copies).
    """
    N, n = f.shape
    m = A.shape[1]
    have = np.zeros(m, dtype=np.bool_)
    K = np.empty((m, m))
    L = np.zeros((n, n))
    W, S, G, R, lam, lstar, g, t, Az, col, z0, Az0 = _scratch(n, m)
    for i in range(N):
        Ai = A[0] if A.shape[0] == 1 else A[i]
        if not _chol(H[0] if H.shape[0] == 1 else H[i], n, L, 0):
            status[i] = _FAILED
            iters[i] = 0
            _fail(Z, Y, work, i)
            continue
        for a in range(n):
            col[a] = -f[i, a]
        _chol_solve(L, n, col, z0)  # z0 = -H^-1 f
        _matvec(Ai, z0, Az0)
        have[:] = False
        st, it, _ = _solve_member(K, have, True, L, Ai, Az0, lo[i], hi[i], work[i], Y[i], primal_tol, dep_tol,
                                  max_iter, W, S, lam, lstar, G, R, g, t, Az, col)  # fmt: skip
        if not _record(st, it, status, iters, Z, Y, work, i):
            continue
        for a in range(n):  # z = z0 - H^-1 A' y
            s = 0.0
            for r in range(m):
                s += Ai[r, a] * Y[i, r]
            col[a] = s
        _chol_solve(L, n, col, g)
        for a in range(n):
            Z[i, a] = z0[a] - g[a]


if AVAILABLE:
    # reassoc + contract let LLVM vectorise the dot products (FMA); no "nnan"/"ninf": infinite bounds are data.
    _jit = njit(cache=True, nogil=True, error_model="numpy", fastmath={"reassoc", "contract"})
    _chol_solve = _jit(_chol_solve)
    _chol = _jit(_chol)
    _forward = _jit(_forward)
    _backward = _jit(_backward)
    _append = _jit(_append)
    _remove = _jit(_remove)
    _column = _jit(_column)
    _scratch = _jit(_scratch)
    _matvec = _jit(_matvec)
    _fail = _jit(_fail)
    _record = _jit(_record)
    _solve_member = _jit(_solve_member)
    _shared_batch = _jit(_shared_batch)
    _member_batch = _jit(_member_batch)


# ---------------------------------------------------------------------------- Python interface
def _check_batch(H, f, A, lo, hi, working):
    """Validate shapes and values; return float64 C-contiguous arrays and the working-set array."""
    f = np.ascontiguousarray(f, dtype=float)
    if f.ndim != 2:
        raise QPError(f"f must have shape (N, n), got shape {f.shape}")
    N, n = f.shape
    H = np.ascontiguousarray(H, dtype=float)
    A = np.ascontiguousarray(A, dtype=float)
    if H.shape not in ((n, n), (N, n, n)):
        raise QPError(f"H must have shape ({n}, {n}) or ({N}, {n}, {n}), got shape {H.shape}")
    if A.ndim not in (2, 3) or A.shape[-1] != n or (A.ndim == 3 and A.shape[0] != N):
        raise QPError(f"A must have shape (m, {n}) or ({N}, m, {n}), got shape {A.shape}")
    m = A.shape[-2]
    lo = np.ascontiguousarray(lo, dtype=float)
    hi = np.ascontiguousarray(hi, dtype=float)
    if lo.shape != (N, m) or hi.shape != (N, m):
        raise QPError(f"lo and hi must have shape ({N}, {m}), got {lo.shape} and {hi.shape}")
    for name, arr in (("H", H), ("f", f), ("A", A)):
        if not np.isfinite(arr).all():
            raise QPError(f"{name} must be finite")
    check_bounds(lo, hi)
    if working is None:
        working = np.zeros((N, m), dtype=np.int8)
    else:
        working = np.array(working, dtype=np.int8)
        if working.shape != (N, m):
            raise QPError(f"working must have shape ({N}, {m}), got shape {working.shape}")
    return H, f, A, lo, hi, working


def check_bounds(lo: np.ndarray, hi: np.ndarray, names: tuple[str, str] = ("lo", "hi"), member: str = "member") -> None:
    """Raise :class:`~solvers.errors.QPError` unless ``lo <= hi`` everywhere (NaN fails); one pass when valid."""
    if (lo <= hi).all():  # a NaN compares False: NaN bounds fail here too
        return
    a, b = names
    if np.isnan(lo).any() or np.isnan(hi).any():
        raise QPError(f"{a} and {b} must not contain NaN")
    i, j = (int(v) for v in np.argwhere(lo > hi)[0])
    raise QPError(f"{a} must not exceed {b}: {member} {i}, row {j}: {a} = {lo[i, j]:g} > {b} = {hi[i, j]:g}")


def _outputs(N: int, n: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Output arrays of one call: ``z`` (N, n), ``y`` (N, m), status codes and iterations (N,)."""
    return np.empty((N, n)), np.empty((N, m)), np.empty(N, dtype=np.int64), np.zeros(N, dtype=np.int64)


def _result(Z, Y, code, iters, working, warm_in, start, engine):
    """Return the :class:`KernelSolution` of a call (a warm hit: solved, with its warm set kept unchanged)."""
    warm_hits = np.sum((code == _SOLVED) & (iters == 0) & np.all(warm_in == working, axis=1))
    status = STATUS_NAMES[code]
    stats = {str(name): int(np.sum(code == c)) for c, name in enumerate(STATUS_NAMES)}
    stats["warm_hits"] = int(warm_hits)
    return KernelSolution(Z, Y, status, code == _SOLVED, iters, working, time.perf_counter() - start, engine, stats)


def solve_batch(
    H: np.ndarray,
    f: np.ndarray,
    A: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    working: np.ndarray | None = None,
    *,
    primal_tol: float = 1e-9,
    max_iter: int | None = None,
    engine: str = "auto",
) -> KernelSolution:
    """Solve N dense QPs ``min 0.5 z'H z + f'z  s.t.  lo <= A z <= hi`` in one call.

    Parameters
    ----------
    H : array_like, shape (n, n) or (N, n, n)
        Symmetric positive definite Hessian, shared or per member.
    f : array_like, shape (N, n)
        Linear terms.
    A : array_like, shape (m, n) or (N, m, n)
        Constraint matrix, shared or per member.
    lo, hi : array_like, shape (N, m)
        Bounds (``-inf`` / ``inf`` allowed, ``lo <= hi``; ``lo == hi`` is an equality).
    working : array_like of int8, shape (N, m), optional
        Warm start: the ``working`` of the previous call (+1 upper active, -1 lower, 0 inactive).
    primal_tol : float
        Absolute tolerance on ``lo <= A z <= hi``.
    max_iter : int, optional
        Working-set changes per member before it is reported ``"max_iter"`` (default ``10 (n + m)``).
    engine : {"auto", "numba", "daqp-loop"}
        ``"auto"``: the compiled kernel when numba is available, else a loop of DAQP calls.

    Returns
    -------
    KernelSolution

    Raises
    ------
    QPError
        On a wrong shape, a non-finite ``H``, ``f`` or ``A``, NaN bounds or ``lo > hi``.
    """
    start = time.perf_counter()
    H, f, A, lo, hi, working = _check_batch(H, f, A, lo, hi, working)
    N, n = f.shape
    m = A.shape[-2]
    max_iter = 10 * (n + m) if max_iter is None else int(max_iter)
    engine = _engine(engine)
    warm_in = working.copy()
    out = _outputs(N, n, m)
    if engine == "daqp-loop":
        _daqp_loop(H, f, A, lo, hi, working, *out, primal_tol)
    elif H.ndim == 2 and A.ndim == 2:  # both shared: factorise once for the whole fleet
        SharedKernel(H, A, primal_tol=primal_tol, max_iter=max_iter).solve_unchecked(f, lo, hi, working, *out)
    else:  # a shared H or A enters with a leading size of 1
        _member_batch(H if H.ndim == 3 else H[None], A if A.ndim == 3 else A[None], f, lo, hi, working, *out,
                      primal_tol, DEP_TOL, max_iter)  # fmt: skip
    return _result(*out, working, warm_in, start, engine)


#: Relative Schur-complement pivot below which a new row counts as linearly dependent on the working set.
DEP_TOL = 1e-10


def _engine(engine: str) -> str:
    if engine == "auto":
        return "numba" if AVAILABLE else "daqp-loop"
    if engine == "numba" and not AVAILABLE:
        raise QPError("engine='numba' needs numba, which is not available here (install numba, unset DMPC_NO_NUMBA)")
    if engine not in ("numba", "daqp-loop"):
        raise QPError(f"engine must be 'auto', 'numba' or 'daqp-loop', got {engine!r}")
    return engine


class SharedKernel:
    """The compiled kernel for members sharing ``H`` and ``A``: the factorisations are done once.

    Parameters
    ----------
    H : array_like, shape (n, n)
        Shared symmetric positive definite Hessian.
    A : array_like, shape (m, n)
        Shared constraint matrix.
    primal_tol : float
        Absolute tolerance on the bounds.
    max_iter : int, optional
        Working-set changes per member (default ``10 (n + m)``).

    Notes
    -----
    The object keeps no per-member state: pass the previous call's ``working`` to warm-start.
    """

    def __init__(self, H: np.ndarray, A: np.ndarray, *, primal_tol: float = 1e-9, max_iter: int | None = None):
        if not AVAILABLE:
            raise QPError("SharedKernel needs numba, which is not available here")
        import scipy.linalg

        self.H = np.ascontiguousarray(H, dtype=float)
        self.A = np.ascontiguousarray(A, dtype=float)
        n = self.H.shape[0]
        if self.H.shape != (n, n) or self.A.ndim != 2 or self.A.shape[1] != n:
            raise QPError(f"H must be (n, n) and A (m, n); got {self.H.shape} and {self.A.shape}")
        self.n, self.m = n, self.A.shape[0]
        try:
            cho = scipy.linalg.cho_factor(self.H)
        except np.linalg.LinAlgError as exc:
            raise QPError("H must be symmetric positive definite") from exc
        Hinv = scipy.linalg.cho_solve(cho, np.eye(n))
        self.Hinv = np.ascontiguousarray(0.5 * (Hinv + Hinv.T))
        self.AHi = np.ascontiguousarray(self.A @ self.Hinv)  # (m, n)
        K = self.AHi @ self.A.T
        self.K = np.ascontiguousarray(0.5 * (K + K.T))  # (m, m)
        self.primal_tol = float(primal_tol)
        self.max_iter = 10 * (n + self.m) if max_iter is None else int(max_iter)

    def solve(self, f: np.ndarray, lo: np.ndarray, hi: np.ndarray, working: np.ndarray | None = None) -> KernelSolution:
        """Solve the members' QPs; ``f`` (N, n), ``lo`` and ``hi`` (N, m), ``working`` (N, m) int8 or None."""
        start = time.perf_counter()
        _, f, _, lo, hi, working = _check_batch(self.H, f, self.A, lo, hi, working)
        warm_in = working.copy()
        out = _outputs(f.shape[0], self.n, self.m)
        self.solve_unchecked(f, lo, hi, working, *out)
        return _result(*out, working, warm_in, start, "numba")

    def solve_unchecked(self, f, lo, hi, working, Z, Y, code, iters) -> None:
        """Solve into preallocated outputs without validation (callers that validated their inputs once)."""
        _shared_batch(self.Hinv, self.AHi, self.K, self.A, f, lo, hi, working, Z, Y, code, iters, self.primal_tol,
                      DEP_TOL, self.max_iter)  # fmt: skip


def _daqp_loop(H, f, A, lo, hi, working, Z, Y, code, iters, primal_tol) -> None:
    """Solve each member with one DAQP call (warm-started from ``working``): the fallback without numba."""
    import daqp

    N, n = f.shape
    m = A.shape[-2]
    for i in range(N):
        Hi = H if H.ndim == 2 else H[i]
        Ai = A if A.ndim == 2 else A[i]
        sense = np.where(working[i] > 0, 1, np.where(working[i] < 0, 3, 0)).astype(np.int32)
        try:
            x, _, flag, info = daqp.solve(Hi, f[i], Ai, hi[i].copy(), lo[i].copy(), sense,
                                          primal_tol=primal_tol)  # fmt: skip
        except Exception:  # a solver that throws is a failed member, never a crash
            x, flag, info = np.full(n, np.nan), -99, {"iterations": 0, "lam": np.full(m, np.nan)}
        iters[i] = int(info.get("iterations", 0))
        if flag in (1, 2) and np.all(np.isfinite(x)):
            code[i] = _SOLVED
            Z[i] = x
            Y[i] = info["lam"]
            working[i] = np.sign(Y[i]).astype(np.int8)
        else:
            code[i] = _INFEASIBLE if flag == -1 else (_MAX_ITER if flag == -4 else _FAILED)
            Z[i] = np.nan
            Y[i] = np.nan
            working[i] = 0


def kkt_residuals(H, f, A, lo, hi, z, y) -> dict[str, np.ndarray]:
    """KKT residuals of solutions ``z`` (N, n), ``y`` (N, m), each (N,), independent of any solver.

    Returns
    -------
    dict
        ``stationarity`` = max |H z + f + A'y|, ``primal`` = max bound violation, ``dual`` = max wrong-signed
        multiplier (``y > 0`` only on upper bounds, ``y < 0`` only on lower), ``complementarity`` = max
        |y| times the distance to its bound.
    """
    H = np.asarray(H, dtype=float)
    A = np.asarray(A, dtype=float)
    Hz = np.einsum("...ij,...j->...i", H, z) if H.ndim == 3 else z @ H.T
    Az = np.einsum("...ij,...j->...i", A, z) if A.ndim == 3 else z @ A.T
    Aty = np.einsum("...ij,...i->...j", A, y) if A.ndim == 3 else y @ A
    stat = np.max(np.abs(Hz + f + Aty), axis=1)
    primal = np.max(np.maximum(np.maximum(Az - hi, lo - Az), 0.0), axis=1)
    dual = np.max(np.maximum(np.where(np.isfinite(hi), 0.0, np.maximum(y, 0.0)),
                             np.where(np.isfinite(lo), 0.0, np.maximum(-y, 0.0))), axis=1)  # fmt: skip
    with np.errstate(invalid="ignore"):
        gap = np.where(y > 0, np.abs(hi - Az), np.where(y < 0, np.abs(Az - lo), 0.0)) * np.abs(y)
    comp = np.max(np.nan_to_num(gap, nan=np.inf), axis=1)
    return {"stationarity": stat, "primal": primal, "dual": dual, "complementarity": comp}
