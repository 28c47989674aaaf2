"""Compiled batched kernel: a warm-started dual active-set solver for many small dense QPs in one call.

Every member ``i`` of a batch solves ``min 0.5 z'H_i z + f_i'z  s.t.  lo_i <= A_i z <= hi_i``
with ``H`` and ``A`` either shared by the whole batch (the linear MPC teams: one
:class:`~dmpc.controllers.mpc.CondensedMPC`, :class:`~solvers.batched.BatchedQP`)
or given per member (the RTI QPs of a team of unicycles).  The loop over the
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

from . import verify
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
_SOLVED, _INFEASIBLE, _MAX_ITER, _FAILED, _INACCURATE = 0, 1, 2, 3, 4
STATUS_NAMES = np.array(["solved", "infeasible", "max_iter", "failed", "inaccurate"])
_STATUS_KEYS = tuple(str(name) for name in STATUS_NAMES)  # the keys of KernelSolution.stats, in this order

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
        ``"solved"`` (the residuals checked, see :mod:`solvers.verify`), ``"infeasible"`` (confirmed by a
        linear program on the constraints), ``"max_iter"``, ``"failed"`` or ``"inaccurate"`` (an answer
        whose residuals or estimated forward error are out of tolerance; ``z`` is NaN) per member.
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
        ``{"solved", "infeasible", "max_iter", "failed", "inaccurate", "warm_hits", "recovered"}`` counts.
    residuals : numpy.ndarray, shape (N, 3)
        ``(primal, dual, complementarity)`` of the answer each status is based on
        (:func:`solvers.verify.residuals`; infinite where there is none).
    recovered : numpy.ndarray of str, shape (N,)
        How a member that failed the first check got its answer: ``""`` (first solve),
        ``"polish"``, ``"daqp"`` or ``"daqp+polish"`` (:func:`solvers.verify.recover`).
    cond : numpy.ndarray, shape (N,)
        ``cond(H)`` of each member (exact for a shared ``H``; per member, a lower bound from the
        Cholesky pivots, replaced by the exact value where it exceeds ``1e6``).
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
    residuals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    recovered: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype="<U11"))
    cond: np.ndarray = field(default_factory=lambda: np.zeros(0))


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


def _solve_member(Kc, have, lazy, L, rinv, A, Ap, Aj, Ax, Az0, lo, hi, work, lam_row, primal_tol, dep_tol, max_iter,
                  W, S, lam, lstar, G, R, g, t, Az, col):  # pragma: no cover - compiled  # fmt: skip
    """Dual active-set iterations of one member; returns ``(status, iterations, working-set size)``.

    ``Kc[j]`` is row ``j`` of the symmetric ``K = A H^-1 A'`` (computed on demand when ``lazy``, from the
    Cholesky factor ``L`` of ``H`` with its reciprocal pivots ``rinv`` (:func:`_factor`), ``A`` and its rows in
    CSR form ``Ap, Aj, Ax``; unused otherwise).
    ``work`` (m,) holds the warm working set on entry and the final one on exit; ``lam_row`` (m,)
    receives the multipliers (OSQP convention).  ``R`` is the Cholesky factor of the working set's Gram
    matrix ``G``: extended by one row when a row is added, recomputed after a removal.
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
            _column(Kc, have, L, rinv, A, Ap, Aj, Ax, j, col)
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
            _column(Kc, have, L, rinv, A, Ap, Aj, Ax, p, col)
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


def _column(Kc, have, L, rinv, A, Ap, Aj, Ax, j, col):  # pragma: no cover - compiled
    """Row ``j`` of ``K = A H^-1 A'`` (= column ``j``) from the factor ``L``, ``rinv`` of ``H`` (:func:`_factor`).

    ``A (H^-1 a_j)``; the product with ``A`` runs over its nonzeros (CSR rows ``Ap, Aj, Ax``).
    """
    n = L.shape[0]
    _factor_solve(L, rinv, n, A[j], col, _first(Ap, Aj, j, n))
    _csr_matvec(Ap, Aj, Ax, col, Kc[j])  # stored as row j: the on-demand K holds valid rows, read as columns
    have[j] = True


def _first(Ap, Aj, j, n):  # pragma: no cover - compiled
    """Return the column of row ``j``'s first nonzero (CSR lists a row's columns in order), ``n`` for an empty row."""
    return Aj[Ap[j]] if Ap[j + 1] > Ap[j] else n


def _warm_columns(Kc, have, L, rinv, A, Ap, Aj, Ax, negf, z0, work, lo, hi, cand, col, B4, O4,
                  first4):  # pragma: no cover  # fmt: skip
    """Compute ``z0 = H^-1 negf`` and the rows of ``K`` the warm start reads (:func:`_solve_member`), four at a time.

    The warm start's rows are those of ``work`` with a finite bound (the first ``n``); ``z0`` and the rows' columns
    ``H^-1 a_j`` are solved in groups of four (:func:`_factor_solve4`, scratch ``B4``, ``O4`` (n, 4) and ``first4``
    (4,)), ``z0`` with the first three rows.  ``have`` marks the rows computed.
    """
    n = L.shape[0]
    nw = 0
    for j in range(work.shape[0]):
        s = work[j]
        if s != 0 and nw < n and np.isfinite(hi[j] if s > 0 else lo[j]):
            cand[nw] = j
            nw += 1
    if nw == 0:
        _factor_solve(L, rinv, n, negf, z0)
        return
    q = -1  # entry -1 is z0's right-hand side, entries 0 .. nw - 1 the rows cand[:nw]
    while q < nw:
        for u in range(4):
            e = q + u
            if e < 0:
                first4[u] = 0
                for a in range(n):
                    B4[a, u] = negf[a]
            elif e < nw:
                j = cand[e]
                first4[u] = _first(Ap, Aj, j, n)
                for a in range(n):
                    B4[a, u] = A[j, a]
            else:  # an unused slot: a zero right-hand side
                first4[u] = n
                for a in range(n):
                    B4[a, u] = 0.0
        _factor_solve4(L, rinv, n, B4, O4, first4)
        for u in range(4):
            e = q + u
            if e < 0:
                for a in range(n):
                    z0[a] = O4[a, u]
            elif e < nw:
                j = cand[e]
                for a in range(n):
                    col[a] = O4[a, u]
                _csr_matvec(Ap, Aj, Ax, col, Kc[j])
                have[j] = True
        q += 4


def _factor_solve4(L, rinv, n, B, O, first):  # pragma: no cover - compiled
    """Four :func:`_factor_solve` at once: ``(L L') O[:, u] = B[:, u]`` for ``u < 4``, ``B[:first[u], u]`` zero.

    ``L`` holds the factor of :func:`_factor` in its lower triangle and its transpose in the upper one.  Column
    ``u`` of ``O`` (n, 4) is zero above ``first[u]``; every other entry is a sum over the terms
    :func:`_factor_solve` forms (zero terms included), the four columns' sums in one loop (each entry of ``L``
    read once for the four, along a row: the factor's for the forward substitution, its transpose's for the
    backward one; the four dependency chains overlap).
    """
    for a in range(n):
        s0, s1, s2, s3 = _subtract4(L[a], O, 0, a, B[a, 0], B[a, 1], B[a, 2], B[a, 3])
        r = rinv[a]
        O[a, 0] = s0 * r if a >= first[0] else 0.0
        O[a, 1] = s1 * r if a >= first[1] else 0.0
        O[a, 2] = s2 * r if a >= first[2] else 0.0
        O[a, 3] = s3 * r if a >= first[3] else 0.0
    for a in range(n - 1, -1, -1):
        Oa = O[a]
        s0, s1, s2, s3 = _subtract4(L[a], O, a + 1, n, Oa[0], Oa[1], Oa[2], Oa[3])
        r = rinv[a]
        Oa[0] = s0 * r
        Oa[1] = s1 * r
        Oa[2] = s2 * r
        Oa[3] = s3 * r


def _subtract4(La, O, start, stop, s0, s1, s2, s3):  # pragma: no cover - compiled
    """Return ``s_u - sum_b La[b] O[b, u]`` over ``start <= b < stop`` for the four columns ``u`` of ``O``."""
    for b in range(start, stop):
        t = La[b]
        Ob = O[b]
        s0 -= t * Ob[0]
        s1 -= t * Ob[1]
        s2 -= t * Ob[2]
        s3 -= t * Ob[3]
    return s0, s1, s2, s3


def _factor(H, n, L, rinv):  # pragma: no cover - compiled
    """Write the Cholesky factor of ``H[:n, :n]`` into ``L`` (mirrored above the diagonal), ``1 / pivot`` in ``rinv``.

    :func:`_chol` with each division by a pivot a product with its reciprocal (no division on the
    dependency chain); False on a pivot <= 0.  Column by column: the entries of one column below its
    pivot do not depend on each other, so they are formed four rows at a time, their four sums in one loop
    (each reads the pivot row's entry once, and the four overlap), then the rows left one by one.  ``H`` is
    symmetric (the kernel's callers check it): its row ``b`` is read for its column ``b`` (contiguous).  Each
    entry below the diagonal is also written to its mirror above it, so that the substitutions with ``L'`` read
    rows too (:func:`_factor_solve`).
    """
    for b in range(n):
        Lb = L[b]
        Hb = H[b]
        s = Hb[b]
        for c in range(b):
            s -= Lb[c] * Lb[c]
        if s <= 0.0:
            return False
        d = np.sqrt(s)
        L[b, b] = d
        r = 1.0 / d
        rinv[b] = r
        a = b + 1
        while a + 3 < n:
            L0, L1, L2, L3 = L[a], L[a + 1], L[a + 2], L[a + 3]
            s0, s1, s2, s3 = Hb[a], Hb[a + 1], Hb[a + 2], Hb[a + 3]
            for c in range(b):
                t = Lb[c]
                s0 -= L0[c] * t
                s1 -= L1[c] * t
                s2 -= L2[c] * t
                s3 -= L3[c] * t
            L0[b] = Lb[a] = s0 * r
            L1[b] = Lb[a + 1] = s1 * r
            L2[b] = Lb[a + 2] = s2 * r
            L3[b] = Lb[a + 3] = s3 * r
            a += 4
        while a < n:
            La = L[a]
            s = Hb[a]
            for c in range(b):
                s -= La[c] * Lb[c]
            La[b] = Lb[a] = s * r
            a += 1
    return True


def _factor_solve(L, rinv, n, rhs, out, first=0):  # pragma: no cover - compiled
    """Solve ``(L L') out = rhs`` with the factor of :func:`_factor` (products with the reciprocal pivots).

    ``rhs[:first]`` is zero (a constraint row's entries before its first nonzero): the forward substitution's
    first ``first`` entries are then zero, set without their sums (whose terms are all zero); the later entries
    are the same sums as from ``first = 0``, zero terms included.  The backward substitution reads ``L'`` along
    the rows of ``L``'s upper triangle (the mirror :func:`_factor` writes).
    """
    for a in range(first):
        out[a] = 0.0
    for a in range(first, n):
        s = rhs[a]
        for b in range(a):
            s -= L[a, b] * out[b]
        out[a] = s * rinv[a]
    for a in range(n - 1, -1, -1):
        s = out[a]
        La = L[a]
        for b in range(a + 1, n):
            s -= La[b] * out[b]
        out[a] = s * rinv[a]


def _csr(A, Ap, Aj, Ax):  # pragma: no cover - compiled
    """Write the nonzeros of ``A`` (m, n) row by row into ``Ap`` (m + 1,), ``Aj``, ``Ax`` (at least m n)."""
    q = 0
    Ap[0] = 0
    for r in range(A.shape[0]):
        for a in range(A.shape[1]):
            if A[r, a] != 0.0:
                Aj[q] = a
                Ax[q] = A[r, a]
                q += 1
        Ap[r + 1] = q


def _exact_rows(Ap, Ax, exact):  # pragma: no cover - compiled
    """Mark the CSR rows whose product with any finite vector is one rounding of the exact value, in any order.

    ``exact[r]``: row ``r`` has at most one nonzero, or two of magnitude 1 (both products exact: their sum is
    rounded once, whatever the order).  The dense sum over such a row (its other terms exact zeros) and the
    sum over its nonzeros are then the same number, a zero's sign aside.
    """
    for r in range(exact.shape[0]):
        k = Ap[r + 1] - Ap[r]
        exact[r] = k <= 1 or (k == 2 and abs(Ax[Ap[r]]) == 1.0 and abs(Ax[Ap[r] + 1]) == 1.0)


def _csr_matvec(Ap, Aj, Ax, x, out):  # pragma: no cover - compiled
    """``out = A x`` for ``A`` in CSR form (``out`` has one entry per row)."""
    for r in range(out.shape[0]):
        s = 0.0
        for q in range(Ap[r], Ap[r + 1]):
            s += Ax[q] * x[Aj[q]]
        out[r] = s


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


def _check_member(Hi, Ai, Ap, Aj, Ax, exact, fi, loi, hii, z, y, W, k, primal_tol, dual_limit, comp_tol, v, r,
                  out):  # pragma: no cover  # fmt: skip
    """Check one answer right after it is formed; return ``True`` when it certainly passes.

    Unscaled residuals (upper bounds of the scaled ones of :mod:`solvers.verify`, whose scales are
    >= 1) from the data: the bound violation of ``v = A z`` computed directly, ``|H z + f + A_W' y_W|``
    and ``|y_j| |v_j - bound_j|`` over the working set ``W[:k]``; written to ``out`` (3,).  ``False``
    means "check in full" (the caller computes the scaled residuals), not "wrong".

    ``Ap, Aj, Ax`` are ``A``'s rows in CSR form and ``exact`` (m,) its rows of :func:`_exact_rows`: with ``z``
    and ``y_W`` finite, those rows' products run over their nonzeros (the numbers of the dense products, a
    zero's sign aside, which none of the three residuals keeps); every other row, or any row when a value is
    not finite (``0 * inf`` is NaN in the dense product), runs over all ``n`` entries.
    """
    n = z.shape[0]
    m = Ai.shape[0]
    sparse = True
    for a in range(n):
        if not np.isfinite(z[a]):
            sparse = False
    for q in range(k):
        if not np.isfinite(y[W[q]]):
            sparse = False
    pviol = 0.0
    for j in range(m):
        t = 0.0
        if sparse and exact[j]:
            for q in range(Ap[j], Ap[j + 1]):
                t += Ax[q] * z[Aj[q]]
        else:
            for a in range(n):
                t += Ai[j, a] * z[a]
        v[j] = t
        d = max(t - hii[j], loi[j] - t)
        if d > pviol:
            pviol = d
    for a in range(n):
        t = fi[a]
        for b in range(n):
            t += Hi[a, b] * z[b]
        r[a] = t
    for q in range(k):
        j = W[q]
        c = y[j]
        if sparse and exact[j]:
            for p in range(Ap[j], Ap[j + 1]):
                r[Aj[p]] += Ax[p] * c
        else:
            for a in range(n):
                r[a] += Ai[j, a] * c
    dres = 0.0
    for a in range(n):
        dres = max(dres, abs(r[a]))
    cres = 0.0
    for q in range(k):
        j = W[q]
        c = y[j]
        if c > 0.0:
            cres = max(cres, c * abs(hii[j] - v[j]))
        elif c < 0.0:
            cres = max(cres, -c * abs(v[j] - loi[j]))
    out[0] = pviol
    out[1] = dres
    out[2] = cres
    return pviol <= primal_tol and dres <= dual_limit and cres <= comp_tol


def _certify(i, Z, z0, F, Z0, Y, W, k, Az, LO, HI, A, H, FF, norms, primal_tol, dual_limit, comp_tol,
             RAW):  # pragma: no cover  # fmt: skip
    """Prove that a shared-``H`` answer passes the check of :mod:`solvers.verify`; ``True`` if it does.

    Mostly from rounding-error bounds, at O(n + |W|) cost: the answer ``z = z0 - sum_W AHi_q y_q``
    (``z0 = -H^-1 f``, ``F = |f|``, ``Z0 = |z0|``) and the kernel's own ``Az`` (computed as ``A z0 - K y``,
    within ``primal_tol / 2`` of every bound) differ from the exact ``A z`` by at most
    ``E_j = a1_j C + gamma krow_j sum|y|`` (standard bounds ``gamma sum |terms|``,
    ``gamma = 4 (n + m + 2) eps``; ``a1`` the rows' 1-norms, ``krow`` the largest ``|K_jq|`` of each row),
    and ``|H z + f + A'y| <= (rho + gamma |H| |H^-1|) (|f| + sum |y_q| |A_q|_1) + |H| e_z``
    (``rho = |H H^-1 - I|``, ``e_z`` the bound on ``|z - z*|``).  Where a bound is not small enough, the
    quantity is computed directly from the data (the rows whose bound does not certify them; the
    stationarity residual).  ``RAW[i]`` receives upper bounds of the scaled residuals (their scales
    bounded from below: ``s_j >= 1``, ``D >= max(1, |f|, sum |y_q| |A_q|_1 / n)``).  ``False`` means
    "check in full" (the caller computes the scaled residuals), not "wrong".
    ``norms = (a1 (m,), ahi (m,), krow (m,), [hnorm, hinv, rho, gamma, max a1, max krow, max ahi])``.  Member ``i``'s
    rows of ``Z``, ``Y``, ``LO``, ``HI``, ``FF`` and ``RAW`` are read by index.
    """
    a1, _, krow, sc = norms
    hnorm, hinv, rho, gamma, a1max, krowmax = sc[0], sc[1], sc[2], sc[3], sc[4], sc[5]
    n = z0.shape[0]
    m = Az.shape[0]
    sumy = 0.0
    cg = 0.0  # max |y_q| |Az_q - bound_q| over the working set
    for q in range(k):
        j = W[q]
        c = Y[i, j]
        if c > 0.0:
            g = c * (HI[i, j] - Az[j])
            sumy += c
        else:
            g = c * (Az[j] - LO[i, j])
            sumy -= c
        if g < 0.0:
            g = -g
        if g > cg:
            cg = g
    sy1 = sc[6] * sumy  # sum |y_q| |AHi_q| <= max |AHi_q| sum |y_q|
    sy2 = a1max * sumy
    ez = gamma * (hinv * F + Z0 + sy1)  # |z - z*|, elementwise
    C = ez + gamma * (hinv * F + 2.0 * Z0 + 2.0 * hinv * sy2)
    gy = gamma * sumy
    D = max(1.0, F, sy2 / n)
    Emax = a1max * C + gy * krowmax
    half = 0.5 * primal_tol
    dres = (rho + gamma * hnorm * hinv) * (F + sy2) + hnorm * ez
    cb = cg + sumy * Emax
    if dres <= dual_limit * D and Emax <= half and cb <= comp_tol * D:  # the common case: the bounds certify all
        RAW[i, 0] = half + Emax
        RAW[i, 1] = dres / D
        RAW[i, 2] = cb / D
        return True
    RAW[i, 0] = np.inf
    RAW[i, 2] = np.inf
    dres /= D
    if not dres <= dual_limit:  # the bound does not certify it: the residual itself (unscaled)
        dres = 0.0
        for a in range(n):
            t = FF[i, a]
            for b in range(n):
                t += H[b, a] * Z[i, b]  # H symmetric: its rows are its columns
            for q in range(k):
                t += A[W[q], a] * Y[i, W[q]]
            dres = max(dres, abs(t))
        if not dres <= dual_limit:
            RAW[i, 1] = dres
            return False
    RAW[i, 1] = dres
    pv = half + Emax
    if not Emax <= half:  # row by row: the rows the bound does not certify are computed directly
        pv = 0.0
        for j in range(m):
            E = a1[j] * C + gy * krow[j]
            x = Az[j]
            d = max(x - HI[i, j], LO[i, j] - x, 0.0) + E
            if d > primal_tol:
                t = 0.0
                for a in range(n):
                    t += A[j, a] * Z[i, a]
                d = max(t - HI[i, j], LO[i, j] - t, 0.0)
                if not d <= primal_tol:
                    return False
            pv = max(pv, d)
    cb = 0.0
    for q in range(k):
        j = W[q]
        c = Y[i, j]
        E = a1[j] * C + gy * krow[j]
        x = Az[j]
        g = (abs(HI[i, j] - x) if c > 0.0 else abs(x - LO[i, j])) + E
        cj = abs(c) * g / D
        if cj > comp_tol:
            t = 0.0
            for a in range(n):
                t += A[j, a] * Z[i, a]
            cj = abs(c) * (abs(HI[i, j] - t) if c > 0.0 else abs(t - LO[i, j])) / D
            if not cj <= comp_tol:
                return False
        cb = max(cb, cj)
    RAW[i, 0] = pv
    RAW[i, 2] = cb
    return True


def _shared_batch(Hinv, AHi, K, A, f, lo, hi, work, Z, Y, status, iters, primal_tol, dep_tol,
                  max_iter, H, dual_limit, comp_tol, ok, raw, norms):  # pragma: no cover  # fmt: skip
    """Members sharing ``H`` (with ``Hinv``, ``AHi = A H^-1`` (m, n), ``K = A H^-1 A'`` precomputed).

    Each answer gets the fast check of :func:`_certify` (``ok[i]``; ``raw[i]``, upper bounds of its scaled
    residuals).  The kernel meets the bounds within ``primal_tol / 2``: the other half is the margin
    the rounding bounds use.
    """
    N, n = f.shape
    m = A.shape[0]
    have = np.ones(m, dtype=np.bool_)
    L = np.eye(n)
    # K is given: no rows computed on demand (the factor's reciprocal pivots and A's CSR rows are unused)
    rinv, Ap, Aj, Ax = np.ones(n), np.zeros(m + 1, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0)
    W, S, G, R, lam, lstar, g, t, Az, col, z0, Az0 = _scratch(n, m)
    for i in range(N):
        ok[i] = False
        F = 0.0
        Z0 = 0.0
        for a in range(n):
            s = 0.0
            for b in range(n):
                s -= Hinv[a, b] * f[i, b]
            z0[a] = s
            F = max(F, abs(f[i, a]))
            Z0 = max(Z0, abs(s))
        _matvec(A, z0, Az0)
        st, it, k = _solve_member(K, have, False, L, rinv, A, Ap, Aj, Ax, Az0, lo[i], hi[i], work[i], Y[i],
                                  0.5 * primal_tol, dep_tol, max_iter, W, S, lam, lstar, G, R, g, t, Az,
                                  col)  # fmt: skip
        if not _record(st, it, status, iters, Z, Y, work, i):
            continue
        for a in range(n):  # z = z0 - H^-1 A_W' y_W (the rows of AHi = A H^-1 are contiguous)
            Z[i, a] = z0[a]
        for b in range(k):
            j = W[b]
            c = Y[i, j]
            for a in range(n):
                Z[i, a] -= AHi[j, a] * c
        ok[i] = _certify(i, Z, z0, F, Z0, Y, W, k, Az, lo, hi, A, H, f, norms, primal_tol, dual_limit, comp_tol, raw)


def _member_batch(H, A, f, lo, hi, work, Z, Y, status, iters, primal_tol, dep_tol, max_iter,
                  cond, dual_tol, accuracy, comp_tol, ok, raw):  # pragma: no cover  # fmt: skip
    """Members with their own ``H[i]`` and ``A[i]`` (rows of ``K`` computed on demand).

    ``H`` (N or 1, n, n) and ``A`` (N or 1, m, n): a leading size of 1 is shared by every member (no copies).
    ``cond[i]`` receives the ratio of the largest to the smallest Cholesky pivot of ``H[i]``, a lower
    bound of ``cond(H[i])``; each answer gets the fast check (:func:`_check_member`, with the dual limit
    ``min(dual_tol, accuracy / cond[i])``): ``ok[i]``, unscaled residuals ``raw[i]``.
    """
    N, n = f.shape
    m = A.shape[1]
    have = np.zeros(m, dtype=np.bool_)
    K = np.empty((m, m))
    L = np.zeros((n, n))
    rinv = np.zeros(n)
    Ap, Aj, Ax = np.zeros(m + 1, dtype=np.int64), np.zeros(m * n, dtype=np.int64), np.zeros(m * n)
    exact = np.zeros(m, dtype=np.bool_)
    W, S, G, R, lam, lstar, g, t, Az, col, z0, Az0 = _scratch(n, m)
    v = np.empty(m)
    negf, cand = np.empty(n), np.empty(m, dtype=np.int64)
    B4, O4, first4 = np.empty((n, 4)), np.empty((n, 4)), np.empty(4, dtype=np.int64)
    for i in range(N):
        ok[i] = False
        Ai = A[0] if A.shape[0] == 1 else A[i]
        Hi = H[0] if H.shape[0] == 1 else H[i]
        if i == 0 or A.shape[0] > 1:
            _csr(Ai, Ap, Aj, Ax)
            _exact_rows(Ap, Ax, exact)
        if not _factor(Hi, n, L, rinv):
            status[i] = _FAILED
            iters[i] = 0
            cond[i] = np.inf
            _fail(Z, Y, work, i)
            continue
        pmax = 0.0
        pmin = np.inf
        for a in range(n):
            pmax = max(pmax, L[a, a] * L[a, a])
            pmin = min(pmin, L[a, a] * L[a, a])
        cond[i] = pmax / pmin if pmin > 0.0 else np.inf
        for a in range(n):
            negf[a] = -f[i, a]
        have[:] = False  # z0 = -H^-1 f, with the rows of K of the warm start
        _warm_columns(K, have, L, rinv, Ai, Ap, Aj, Ax, negf, z0, work[i], lo[i], hi[i], cand, col, B4, O4, first4)
        _csr_matvec(Ap, Aj, Ax, z0, Az0)
        st, it, k = _solve_member(K, have, True, L, rinv, Ai, Ap, Aj, Ax, Az0, lo[i], hi[i], work[i], Y[i], primal_tol,
                                  dep_tol, max_iter, W, S, lam, lstar, G, R, g, t, Az, col)  # fmt: skip
        if not _record(st, it, status, iters, Z, Y, work, i):
            continue
        if k == 0:  # no active row: y = 0, z = z0 (what the products below give, exactly)
            for a in range(n):
                Z[i, a] = z0[a]
        else:
            for a in range(n):  # z = z0 - H^-1 A' y, A' y over the working set's rows (y is zero elsewhere)
                col[a] = 0.0
            for b in range(k):
                j = W[b]
                c = Y[i, j]
                for q in range(Ap[j], Ap[j + 1]):
                    col[Aj[q]] += Ax[q] * c
            _factor_solve(L, rinv, n, col, g)
            for a in range(n):
                Z[i, a] = z0[a] - g[a]
        limit = min(dual_tol, accuracy / cond[i]) if cond[i] * n * 2.220446049250313e-16 <= accuracy else -1.0
        ok[i] = _check_member(Hi, Ai, Ap, Aj, Ax, exact, f[i], lo[i], hi[i], Z[i], Y[i], W, k, primal_tol, limit,
                              comp_tol, v, col, raw[i])  # fmt: skip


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
    _csr = _jit(_csr)
    _exact_rows = _jit(_exact_rows)
    _factor = _jit(_factor)
    _factor_solve = _jit(_factor_solve)
    _factor_solve4 = _jit(_factor_solve4)
    _first = _jit(_first)
    _warm_columns = _jit(_warm_columns)
    _csr_matvec = _jit(_csr_matvec)
    _scratch = _jit(_scratch)
    _matvec = _jit(_matvec)
    _fail = _jit(_fail)
    _record = _jit(_record)
    _solve_member = _jit(_solve_member)
    # The checks run once per member, right after its answer: inlined into the members' loops.
    _inline = njit(cache=True, nogil=True, error_model="numpy", fastmath={"reassoc", "contract"}, inline="always")
    _check_member = _inline(_check_member)
    _subtract4 = _inline(_subtract4)
    _certify = _inline(_certify)
    _shared_batch = _jit(_shared_batch)
    _member_batch = _jit(_member_batch)


# ---------------------------------------------------------------------------- Python interface
def _asymmetry(H, worst, scale):  # pragma: no cover - compiled
    """``worst[i] = max |H_i - H_i'|`` and ``scale[i] = max(1, max |H_i|)`` of ``H`` (N, n, n), in one pass."""
    N, n = H.shape[0], H.shape[1]
    for i in range(N):
        w = 0.0
        sc = 1.0
        for a in range(n):
            sc = max(sc, abs(H[i, a, a]))
            for b in range(a):
                w = max(w, abs(H[i, a, b] - H[i, b, a]))
                sc = max(sc, abs(H[i, a, b]), abs(H[i, b, a]))
        worst[i] = w
        scale[i] = sc


def _inspect(H, worst, scale):  # pragma: no cover - compiled
    """One pass over ``H`` (N, n, n): asymmetry and scale per member (as :func:`_asymmetry`), and finiteness.

    Returns whether every entry is finite (``scale`` is then ``max(1, max |H_i|)``; undefined otherwise).
    Nothing is written: a Hessian symmetric to the last bit (``G' W G`` built as ``X X'``) is used as given.
    ``H`` is C-contiguous.  Magnitude and finiteness come from the bits, over each member's contiguous entries
    (an integer maximum, which compiles to vector code): without the sign bit, a finite double's bits order
    as its magnitude does, and the non-finite ones (exponent all ones) lie above every finite one.
    """
    N, n = H.shape[0], H.shape[1]
    finite = True
    as_bits = np.empty(1, dtype=np.uint64)
    as_float = as_bits.view(np.float64)
    magnitude = np.uint64(0x7FFFFFFFFFFFFFFF)
    for i in range(N):
        Hi = H[i]
        bits = Hi.reshape(n * n).view(np.uint64)
        top = np.uint64(0)
        for k in range(n * n):
            v = bits[k] & magnitude
            top = v if v > top else top
        w = 0.0
        for a in range(n):
            for b in range(a):
                d = abs(Hi[a, b] - Hi[b, a])
                w = d if d > w else w
        if top >= np.uint64(0x7FF0000000000000):
            finite = False
        as_bits[0] = top
        m = as_float[0]
        worst[i] = w
        scale[i] = m if m > 1.0 else 1.0
    return finite


def _plain_data(f, A, lo, hi, max_magnitude):  # pragma: no cover - compiled
    """Return whether :func:`_check_batch` accepts ``f``, ``A``, ``lo``, ``hi`` (flattened) without a message.

    ``f`` and ``A`` finite and at most ``max_magnitude`` in magnitude; every bound row admits a point
    (``lo <= hi``, NaN failing, ``lo < inf``, ``hi > -inf``: :func:`check_bounds`) with its finite bounds at most
    ``max_magnitude`` in magnitude.  One pass, no temporaries; ``False`` means "check in the usual way".
    """
    for arr in (f, A):
        for k in range(arr.shape[0]):
            if not abs(arr[k]) <= max_magnitude:  # NaN and infinities fail
                return False
    for k in range(lo.shape[0]):
        a = lo[k]
        b = hi[k]
        if not (a <= b and a < np.inf and b > -np.inf):
            return False
        if (abs(a) > max_magnitude and a != -np.inf) or (abs(b) > max_magnitude and b != np.inf):
            return False
    return True


def _symmetrized(H, out):  # pragma: no cover - compiled
    """``out = (H + H') / 2`` of ``H`` (N, n, n), in one pass."""
    N, n = H.shape[0], H.shape[1]
    for i in range(N):
        for a in range(n):
            out[i, a, a] = H[i, a, a]
            for b in range(a):
                h = 0.5 * (H[i, a, b] + H[i, b, a])
                out[i, a, b] = h
                out[i, b, a] = h


if AVAILABLE:
    _asymmetry = njit(cache=True, nogil=True, error_model="numpy")(_asymmetry)
    _inspect = njit(cache=True, nogil=True, error_model="numpy")(_inspect)
    _symmetrized = njit(cache=True, nogil=True, error_model="numpy")(_symmetrized)
    _plain_data = njit(cache=True, nogil=True, error_model="numpy")(_plain_data)


#: Largest magnitude of an entry of ``H``, ``f``, ``A`` or a finite bound: beyond it the products the solvers
#: form (``A H^-1 A'``, ``H z``) overflow (the ``dmpc.validation.MAX_MAGNITUDE`` of the library).
MAX_MAGNITUDE = 1e150


def _real_array(name: str, value: object) -> np.ndarray:
    """``value`` as a C-contiguous float64 array, or a :class:`QPError` naming ``name`` (no complex, no strings)."""
    try:
        arr = np.asarray(value)
        if arr.dtype.kind not in "biuf":
            raise TypeError(f"dtype {arr.dtype}")
        return np.ascontiguousarray(arr, dtype=float)
    except (TypeError, ValueError) as exc:
        raise QPError(f"{name} must be a real numeric array, got {type(value).__name__} "
                      f"({exc})") from exc  # fmt: skip


def check_tolerances(**tols: float) -> None:
    """Raise :class:`QPError` unless every tolerance is a finite number > 0."""
    for name, tol in tols.items():
        if isinstance(tol, bool) or not isinstance(tol, (int, float, np.floating)) or not (0 < tol < np.inf):
            raise QPError(f"{name} must be a finite number > 0, got {tol!r}")


def _check_batch(H, f, A, lo, hi, working):
    """Validate shapes and values; return float64 C-contiguous arrays and the working-set array."""
    f = _real_array("f", f)
    if f.ndim != 2:
        raise QPError(f"f must have shape (N, n), got shape {f.shape}")
    N, n = f.shape
    H = _real_array("H", H)
    A = _real_array("A", A)
    if H.shape not in ((n, n), (N, n, n)):
        raise QPError(f"H must have shape ({n}, {n}) or ({N}, {n}, {n}), got shape {H.shape}")
    if A.ndim not in (2, 3) or A.shape[-1] != n or (A.ndim == 3 and A.shape[0] != N):
        raise QPError(f"A must have shape (m, {n}) or ({N}, m, {n}), got shape {A.shape}")
    m = A.shape[-2]
    lo = _real_array("lo", lo)
    hi = _real_array("hi", hi)
    if lo.shape != (N, m) or hi.shape != (N, m):
        raise QPError(f"lo and hi must have shape ({N}, {m}), got {lo.shape} and {hi.shape}")
    # H in one compiled pass where it can (finite, magnitude, symmetry; symmetrised into a new array in a second
    # pass where it is not symmetric to the last bit), with the checks and messages of the plain path, in the same
    # order.
    fast_H = AVAILABLE and H.size > 0
    if fast_H:
        H3 = H if H.ndim == 3 else H[None]
        worst, scale = np.empty(H3.shape[0]), np.empty(H3.shape[0])
        if not _inspect(H3, worst, scale):
            raise QPError("H must be finite")
        if scale.max() > MAX_MAGNITUDE:
            raise QPError(f"H must be at most {MAX_MAGNITUDE:g} in magnitude (beyond it the solver's products "
                          f"overflow), got {np.abs(H).max():g}")  # fmt: skip
    # f, A and the bounds in one compiled pass where H took one: valid data skip the checks below (whose messages, in
    # their order, are what anything else gets)
    plain = fast_H and _plain_data(f.reshape(-1), A.reshape(-1), lo.reshape(-1), hi.reshape(-1), MAX_MAGNITUDE)
    for name, arr in (("H", H), ("f", f), ("A", A)):
        if (name == "H" and fast_H) or plain:
            continue
        if not np.isfinite(arr).all():
            raise QPError(f"{name} must be finite")
        if arr.size and np.abs(arr).max() > MAX_MAGNITUDE:
            raise QPError(f"{name} must be at most {MAX_MAGNITUDE:g} in magnitude (beyond it the solver's products "
                          f"overflow), got {np.abs(arr).max():g}")  # fmt: skip
    if fast_H:
        _refuse_asymmetry(H, worst if H.ndim == 3 else worst[0], scale if H.ndim == 3 else scale[0])
        if np.any(worst):
            Hs = np.empty_like(H3)
            _symmetrized(H3, Hs)
            H = Hs if H.ndim == 3 else Hs[0]
    else:
        H = symmetric(H)
    if not plain:
        check_bounds(lo, hi)
        for name, arr in (("lo", lo), ("hi", hi)):
            fin = arr[np.isfinite(arr)]
            if fin.size and np.abs(fin).max() > MAX_MAGNITUDE:
                raise QPError(f"finite {name} must be at most {MAX_MAGNITUDE:g} in magnitude (use inf for no "
                              f"bound), got {np.abs(fin).max():g}")  # fmt: skip
    if working is None:
        working = np.zeros((N, m), dtype=np.int8)
    elif isinstance(working, np.ndarray) and working.dtype == np.int8 and working.shape == (N, m):
        if working.size and (working.min() < -1 or working.max() > 1):  # int8: -1, 0, 1 are the values in [-1, 1]
            raise QPError("working must hold -1 (lower bound active), 0 or +1 (upper bound active) only")
        working = working.copy()
    else:
        w = _real_array("working", working)
        if w.shape != (N, m):
            raise QPError(f"working must have shape ({N}, {m}), got shape {w.shape}")
        if not np.isin(w, (-1.0, 0.0, 1.0)).all():
            raise QPError("working must hold -1 (lower bound active), 0 or +1 (upper bound active) only")
        working = w.astype(np.int8)
    return H, f, A, lo, hi, working


#: Largest asymmetry ``max |H - H'| / max(1, max |H|)`` that counts as rounding (``H`` is then symmetrised).
SYMMETRY_TOL = 1e-10


def symmetric(H: np.ndarray, name: str = "H") -> np.ndarray:
    """Return ``(H + H') / 2`` of ``H`` (n, n) or (N, n, n), refusing an asymmetry beyond rounding.

    The rule: ``max |H - H'| <= SYMMETRY_TOL max(1, max |H|)`` per member (the asymmetry of a product
    like ``G' W G`` assembled in floating point) is symmetrised; anything larger is a wrong Hessian and
    raises :class:`~solvers.errors.QPError` naming the member and the entry (the solvers read one
    triangle only, so they would otherwise solve a different problem).
    """
    H3 = H if H.ndim == 3 else H[None]
    if AVAILABLE and H3.dtype == np.float64 and H3.flags.c_contiguous:
        worst, scale = np.empty(H3.shape[0]), np.empty(H3.shape[0])
        _asymmetry(H3, worst, scale)  # one compiled pass, no temporaries
        if H.ndim == 2:
            worst, scale = worst[0], scale[0]
    else:
        worst = np.abs(H - np.swapaxes(H, -1, -2)).max(axis=(-2, -1))
        scale = np.maximum(1.0, np.abs(H).max(axis=(-2, -1)))
    _refuse_asymmetry(H, worst, scale, name)
    if not np.any(worst):
        return H
    return np.ascontiguousarray(0.5 * (H + np.swapaxes(H, -1, -2)))


def _refuse_asymmetry(H: np.ndarray, worst: np.ndarray, scale: np.ndarray, name: str = "H") -> None:
    """Raise the :class:`QPError` of :func:`symmetric` where ``worst > SYMMETRY_TOL * scale`` (per member)."""
    bad = worst > SYMMETRY_TOL * scale
    if np.any(bad):
        Ht = np.swapaxes(H, -1, -2)
        diff = np.abs(H - Ht)
        if H.ndim == 3:
            i = int(np.flatnonzero(bad)[0])
            a, b = np.unravel_index(int(np.argmax(diff[i])), diff.shape[1:])
            where = f"member {i}, "
            hab, hba = H[i, a, b], H[i, b, a]
        else:
            a, b = np.unravel_index(int(np.argmax(diff)), diff.shape)
            where, hab, hba = "", H[a, b], H[b, a]
        raise QPError(f"{name} must be symmetric: {where}{name}[{a}, {b}] = {hab:.6g} but {name}[{b}, {a}] = "
                      f"{hba:.6g} (asymmetries up to {SYMMETRY_TOL:g} max(1, |{name}|) are rounding, "
                      "and symmetrised)")  # fmt: skip


def check_bounds(lo: np.ndarray, hi: np.ndarray, names: tuple[str, str] = ("lo", "hi"), member: str = "member") -> None:
    """Raise :class:`~solvers.errors.QPError` unless every row admits a point; one pass when valid.

    ``lo <= hi`` everywhere (NaN fails), ``lo < +inf`` and ``hi > -inf`` (an infinite equality or a
    bound no number meets); the message names the member and the row.
    """
    if (lo <= hi).all() and (lo < np.inf).all() and (hi > -np.inf).all():  # NaN compares False: fails here too
        return
    a, b = names
    if np.isnan(lo).any() or np.isnan(hi).any():
        i, j = (int(v) for v in np.argwhere(np.isnan(lo) | np.isnan(hi))[0])
        raise QPError(f"{a} and {b} must not contain NaN: {member} {i}, row {j}")
    bad = np.argwhere(lo > hi)
    if bad.size:
        i, j = (int(v) for v in bad[0])
        raise QPError(f"{a} must not exceed {b}: {member} {i}, row {j}: {a} = {lo[i, j]:g} > {b} = {hi[i, j]:g}")
    i, j = (int(v) for v in np.argwhere((lo == np.inf) | (hi == -np.inf))[0])
    what = "an infinite equality" if lo[i, j] == hi[i, j] else "a bound no number meets"
    raise QPError(f"{member} {i}, row {j}: {a} = {lo[i, j]:g}, {b} = {hi[i, j]:g} is {what} "
                  f"({a} must be < inf and {b} > -inf)")  # fmt: skip


def _outputs(N: int, n: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Output arrays of one call: ``z`` (N, n), ``y`` (N, m), status codes and iterations (N,)."""
    return np.empty((N, n)), np.empty((N, m)), np.empty(N, dtype=np.int64), np.zeros(N, dtype=np.int64)


def _result(Z, Y, code, iters, working, warm_in, start, engine, res, how, cond):
    """Return the :class:`KernelSolution` of a call (a warm hit: solved, with its warm set kept unchanged)."""
    hit = np.flatnonzero((code == _SOLVED) & (iters == 0))  # solved without a working-set change...
    if hit.size == code.shape[0]:  # every member (no selection to copy)
        warm_hits = int(np.count_nonzero((warm_in == working).all(axis=1)))  # ...kept
    else:
        warm_hits = int(np.count_nonzero(np.all(warm_in[hit] == working[hit], axis=1))) if hit.size else 0
    status = STATUS_NAMES[code]
    stats = dict(zip(_STATUS_KEYS, np.bincount(code, minlength=len(_STATUS_KEYS)).tolist()))
    stats["warm_hits"] = warm_hits
    if how is None:  # nothing recovered
        how = np.zeros(code.shape[0], dtype="<U11")
        stats["recovered"] = 0
    else:
        stats["recovered"] = int(np.count_nonzero(how))
    return KernelSolution(Z, Y, status, code == _SOLVED, iters, working, time.perf_counter() - start, engine, stats,
                          res, how, cond)  # fmt: skip


def exact_cond(H: np.ndarray) -> np.ndarray:
    """Return ``cond(H)`` (2-norm) of ``H`` (n, n) or each of (k, n, n); ``inf`` when not positive definite."""
    w = np.linalg.eigvalsh(H)
    lo, hi = w[..., 0], w[..., -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(lo > 0, hi / np.where(lo > 0, lo, 1.0), np.inf)


def dual_limit(cond: float, n: int, dual_tol: float) -> float:
    """Return the unscaled stationarity residual below which an answer is certainly within the tolerances.

    ``min(dual_tol, ACCURACY / cond)`` (the accuracy estimate of :mod:`solvers.verify`), or -1 when even an
    exact answer would fail the estimate (``cond n eps > ACCURACY``: the full check decides).
    """
    if not cond * n * verify._EPS <= verify.ACCURACY:
        return -1.0
    return min(dual_tol, verify.ACCURACY / cond)


def verify_batch(H, f, A, lo, hi, Z, Y, code, working, cond, primal_tol, dual_tol, fast=None):
    """Check every member's answer after a solve and give the failures a second try (in place).

    See :mod:`solvers.verify`: residuals within ``primal_tol`` / ``dual_tol``, an estimated forward error
    within :data:`~solvers.verify.ACCURACY`, infeasibility confirmed by a linear program; a member
    that fails gets :func:`~solvers.verify.recover`, and what still fails is ``"inaccurate"`` (a
    solved claim that did not hold), ``"failed"`` (a feasible member called infeasible) or keeps its
    ``"max_iter"`` / ``"failed"``, with a NaN answer.  ``cond`` (N,) is updated where a lower bound
    above :data:`~solvers.verify.COND_CHECK` is replaced by the exact value.

    ``fast`` is ``(ok (N,), raw (N, 3))`` of the compiled kernel's fast check (:func:`_check_member`): the
    members it passed are not checked again (their unscaled residuals bound the scaled ones); without
    it every member is checked in full.

    Returns
    -------
    residuals : numpy.ndarray, shape (N, 3)
        The scaled residuals, or for members the fast check passed their unscaled upper bounds.
    recovered : numpy.ndarray of str, shape (N,), or None
        ``None`` when every member passed the fast check (nothing was recovered).
    """
    N, n = f.shape
    if fast is not None and fast[0].all():  # the common case: every answer passed the fast check (all solved)
        return fast[1], None
    how = np.full(N, "", dtype="<U11")
    solved = code == _SOLVED
    if fast is not None:
        ok, res = fast
        ok = ok & solved
        res[~solved] = np.inf
        todo = np.flatnonzero(~ok & solved)
        if todo.size:
            res[todo] = verify.residuals(H if H.ndim == 2 else H[todo], A if A.ndim == 2 else A[todo], f[todo],
                                         lo[todo], hi[todo], Z[todo], Y[todo])  # fmt: skip
    else:
        ok = np.zeros(N, dtype=bool)
        res = verify.residuals(H, A, f, lo, hi, Z, Y)
    if H.ndim == 3:
        big = np.flatnonzero(~ok & (cond > verify.COND_CHECK))
        if big.size:
            cond[big] = exact_cond(H[big])
    good = ok | (solved & verify.passes(res, primal_tol, dual_tol) & verify.accurate(res, cond, n))
    if good.all():
        return res, how
    for i in np.flatnonzero(~good):
        Hi = H if H.ndim == 2 else H[i]
        Ai = A if A.ndim == 2 else A[i]
        if code[i] == _INFEASIBLE:
            if verify.feasible_lp(Ai, lo[i], hi[i]) is False:
                continue  # confirmed: no point satisfies the constraints
        signs = working[i].copy() if solved[i] else None
        # A Hessian that is not positive definite (cond = inf) is not a QP this solver takes: no second try
        # (a stationary point of a non-convex problem would pass the residual checks).
        got = None
        if np.isfinite(cond[i]):
            got = verify.recover(Hi, f[i], Ai, lo[i], hi[i], signs, primal_tol, dual_tol, float(cond[i]))
        if got is not None:
            Z[i], Y[i], res[i], how[i] = got
            code[i] = _SOLVED
            working[i] = np.sign(Y[i]).astype(np.int8)
            continue
        if not np.isfinite(cond[i]):
            code[i] = _FAILED  # H is not positive definite (the kernel's Cholesky, or the exact eigenvalues)
        elif solved[i]:
            code[i] = _INACCURATE
        elif code[i] == _INFEASIBLE:
            code[i] = _FAILED  # the constraints admit a point: the infeasibility claim was wrong
        Z[i] = np.nan
        Y[i] = np.nan
        working[i] = 0
    return res, how


def solve_batch(
    H: np.ndarray,
    f: np.ndarray,
    A: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    working: np.ndarray | None = None,
    *,
    primal_tol: float = 1e-9,
    dual_tol: float = verify.DUAL_TOL,
    max_iter: int | None = None,
    engine: str = "auto",
) -> KernelSolution:
    """Solve N dense QPs ``min 0.5 z'H z + f'z  s.t.  lo <= A z <= hi`` in one call, every answer checked.

    Parameters
    ----------
    H : array_like, shape (n, n) or (N, n, n)
        Symmetric positive definite Hessian, shared or per member (an asymmetry beyond rounding is
        refused, see :func:`symmetric`).
    f : array_like, shape (N, n)
        Linear terms.
    A : array_like, shape (m, n) or (N, m, n)
        Constraint matrix, shared or per member.
    lo, hi : array_like, shape (N, m)
        Bounds (``-inf`` / ``inf`` allowed, ``lo <= hi``; ``lo == hi`` is an equality; ``lo = inf`` or
        ``hi = -inf`` is refused).
    working : array_like of int8, shape (N, m), optional
        Warm start: the ``working`` of the previous call (+1 upper active, -1 lower, 0 inactive).
    primal_tol : float
        Tolerance on ``lo <= A z <= hi`` (scaled by the rows' terms, :mod:`solvers.verify`).
    dual_tol : float
        Tolerance on the scaled stationarity and complementarity residuals (:mod:`solvers.verify`).
    max_iter : int, optional
        Working-set changes per member before it is reported ``"max_iter"`` (default ``10 (n + m)``).
    engine : {"auto", "numba", "daqp-loop"}
        ``"auto"``: the compiled kernel when numba is available, else a loop of DAQP calls.

    Returns
    -------
    KernelSolution
        ``"solved"`` only for answers whose residuals are within the tolerances (after a second try
        where the first answer failed them, :func:`verify_batch`).

    Raises
    ------
    QPError
        On a wrong shape, a non-finite ``H``, ``f`` or ``A``, an asymmetric ``H``, NaN bounds,
        ``lo > hi``, or an infinite equality (the message names the member and the row).
    """
    start = time.perf_counter()
    check_tolerances(primal_tol=primal_tol, dual_tol=dual_tol)
    H, f, A, lo, hi, working = _check_batch(H, f, A, lo, hi, working)
    N, n = f.shape
    m = A.shape[-2]
    if max_iter is not None and (isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer))
                                 or max_iter < 0):  # fmt: skip
        raise QPError(f"max_iter must be an integer >= 0 or None, got {max_iter!r}")
    max_iter = 10 * (n + m) if max_iter is None else int(max_iter)
    engine = _engine(engine)
    warm_in = working.copy()
    out = _outputs(N, n, m)
    if engine == "daqp-loop":
        _daqp_loop(H, f, A, lo, hi, working, *out, primal_tol)
        cond = np.broadcast_to(exact_cond(H), (N,)).copy()
    elif H.ndim == 2 and A.ndim == 2:  # both shared: factorise once for the whole fleet
        sk = SharedKernel(H, A, primal_tol=primal_tol, dual_tol=dual_tol, max_iter=max_iter)
        fast = sk.solve_unchecked(f, lo, hi, working, *out)
        cond = np.full(N, sk.cond)
    else:  # a shared H or A enters with a leading size of 1
        cond = np.empty(N)
        fast = (np.empty(N, dtype=np.bool_), np.empty((N, 3)))
        _member_batch(H if H.ndim == 3 else H[None], A if A.ndim == 3 else A[None], f, lo, hi, working, *out,
                      primal_tol, DEP_TOL, max_iter, cond, dual_tol, verify.ACCURACY, dual_tol, *fast)  # fmt: skip
    if engine == "daqp-loop":
        fast = None
    res, how = verify_batch(H, f, A, lo, hi, out[0], out[1], out[2], working, cond, primal_tol, dual_tol, fast)
    return _result(*out, working, warm_in, start, engine, res, how, cond)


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
    primal_tol, dual_tol : float
        Tolerances of the residual checks (:mod:`solvers.verify`).
    max_iter : int, optional
        Working-set changes per member (default ``10 (n + m)``).

    Notes
    -----
    The object keeps no per-member state: pass the previous call's ``working`` to warm-start.
    """

    def __init__(self, H: np.ndarray, A: np.ndarray, *, primal_tol: float = 1e-9, dual_tol: float = verify.DUAL_TOL,
                 max_iter: int | None = None):  # fmt: skip
        if not AVAILABLE:
            raise QPError("SharedKernel needs numba, which is not available here")
        import scipy.linalg

        check_tolerances(primal_tol=primal_tol, dual_tol=dual_tol)
        self.H = _real_array("H", H)
        self.A = _real_array("A", A)
        n = self.H.shape[0]
        if self.H.shape != (n, n) or self.A.ndim != 2 or self.A.shape[1] != n:
            raise QPError(f"H must be (n, n) and A (m, n); got {self.H.shape} and {self.A.shape}")
        if not (np.isfinite(self.H).all() and np.isfinite(self.A).all()):
            raise QPError("H and A must be finite")
        if max(np.abs(self.H).max(initial=0.0), np.abs(self.A).max(initial=0.0)) > MAX_MAGNITUDE:
            raise QPError(f"H and A must be at most {MAX_MAGNITUDE:g} in magnitude (beyond it the solver's products "
                          "overflow)")  # fmt: skip
        self.H = symmetric(self.H)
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
        self.dual_tol = float(dual_tol)
        self.max_iter = 10 * (n + self.m) if max_iter is None else int(max_iter)
        #: ``cond(H)`` (2-norm), for the accuracy estimate of every answer.
        self.cond = float(exact_cond(self.H))
        self._limit = dual_limit(self.cond, n, self.dual_tol)
        # Norms of the rounding-error bounds of the fast check (_bound_check).
        a1 = np.abs(self.A).sum(axis=1)
        hinv = float(np.abs(self.Hinv).sum(axis=1).max()) if n else 0.0
        hnorm = float(np.abs(self.H).sum(axis=1).max()) if n else 0.0
        gamma = 4.0 * (n + self.m + 2) * float(np.finfo(float).eps)
        rho = float(np.abs(self.H @ self.Hinv - np.eye(n)).sum(axis=1).max()) if n else 0.0
        krow = np.abs(self.K).max(axis=1, initial=0.0)
        self._norms = (np.ascontiguousarray(a1), np.ascontiguousarray(np.abs(self.AHi).max(axis=1, initial=0.0)),
                       np.ascontiguousarray(krow),
                       np.array([hnorm, hinv, rho, gamma, float(a1.max(initial=0.0)), float(krow.max(initial=0.0)),
                                 float(np.abs(self.AHi).max(initial=0.0))]))  # fmt: skip

    def solve(self, f: np.ndarray, lo: np.ndarray, hi: np.ndarray, working: np.ndarray | None = None) -> KernelSolution:
        """Solve the members' QPs; ``f`` (N, n), ``lo`` and ``hi`` (N, m), ``working`` (N, m) int8 or None."""
        start = time.perf_counter()
        _, f, _, lo, hi, working = _check_batch(self.H, f, self.A, lo, hi, working)
        warm_in = working.copy()
        out = _outputs(f.shape[0], self.n, self.m)
        fast = self.solve_unchecked(f, lo, hi, working, *out)
        res, how = self.verify(f, lo, hi, *out[:3], working, fast)
        return _result(*out, working, warm_in, start, "numba", res, how, np.full(f.shape[0], self.cond))

    def verify(self, f, lo, hi, Z, Y, code, working, fast=None) -> tuple[np.ndarray, np.ndarray]:
        """Check answers of :meth:`solve_unchecked` in place (:func:`verify_batch`); return residuals, recovered."""
        cond = np.full(f.shape[0], self.cond)
        return verify_batch(self.H, f, self.A, lo, hi, Z, Y, code, working, cond, self.primal_tol, self.dual_tol,
                            fast)  # fmt: skip

    def solve_unchecked(self, f, lo, hi, working, Z, Y, code, iters) -> tuple[np.ndarray, np.ndarray]:
        """Solve into preallocated outputs without validation (callers that validated their inputs once).

        Returns the fast check ``(ok (N,), raw residuals (N, 3))`` for :meth:`verify`; the answers are not
        trustworthy before :meth:`verify` has run.
        """
        N = f.shape[0]
        ok, raw = np.empty(N, dtype=np.bool_), np.empty((N, 3))
        _shared_batch(self.Hinv, self.AHi, self.K, self.A, f, lo, hi, working, Z, Y, code, iters, self.primal_tol,
                      DEP_TOL, self.max_iter, self.H, self._limit, self.dual_tol, ok, raw, self._norms)  # fmt: skip
        return ok, raw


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
