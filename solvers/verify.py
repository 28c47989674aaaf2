"""What a batched QP solver may call "solved": residuals checked after every solve, and a robust second try.

Every member ``i`` of a batch solves ``min 0.5 z'H z + f'z  s.t.  lo <= A z <= hi``.  After the
solve, its answer ``(z, y)`` (``y`` in OSQP's convention: positive on an active upper bound,
negative on an active lower one) is checked against three residuals, computed here from the
data alone (:func:`residuals`), with ``v = A z``, the row scales ``s_j = max(1, sum_k |A_jk z_k|)``
and the dual scale ``D = max(1, max_a (sum_b |H_ab z_b| + |f_a| + sum_j |A_ja y_j|))`` (the size of the
terms of the stationarity condition: its rounding floor is ``D eps``):

- **primal** ``max_j max(v_j - hi_j, lo_j - v_j, 0) / s_j`` (a bound violation relative to the size of
  the row's terms: absolute for ``|z| <= 1``);
- **dual** (stationarity) ``|H z + f + A'y| / D``;
- **complementarity** ``max_j |y_j| g_j / (D s_j)``, ``g_j`` the distance of ``v_j`` from the bound the
  sign of ``y_j`` names (infinite when that bound is infinite: a multiplier on a bound that does
  not exist is a wrong answer).

A member is solved only when primal <= ``primal_tol`` and dual, complementarity <= ``dual_tol``,
and when its answer is accurate: where ``H`` is ill-conditioned the forward error of any
double-precision answer is about ``cond(H)`` times its backward error, so a member with
``cond(H) max(dual, n eps) > ACCURACY`` (1e-6) is ``"inaccurate"``, not solved (``cond(H)`` exact
for a shared ``H``; per member, the Cholesky pivots' ratio, a lower bound, triggers the exact
value).

A member that fails a check, or that the first solver reports ``"max_iter"`` or ``"failed"``, gets a
second try (:func:`recover`): the equality-constrained QP of its final working set solved by a
null-space method on an SVD of the active rows (rank-revealing: dependent rows do not break it),
then DAQP from a cold start and the same polish of DAQP's active set; the first answer that passes
the checks is kept.  An ``"infeasible"`` claim is kept only when a linear program on the
constraints alone (HiGHS, through ``scipy.optimize.linprog``) confirms it; otherwise the member
gets the second try too.  What passes nothing is reported ``"inaccurate"`` (or keeps its
``"max_iter"``/``"failed"``), with its residuals: never a wrong "solved".
"""

from __future__ import annotations

import os
import warnings

import numpy as np

try:
    if os.environ.get("DMPC_NO_NUMBA"):
        raise ImportError("disabled by DMPC_NO_NUMBA")
    from numba import njit
except ImportError:  # pragma: no cover - the numpy path below stands in
    njit = None

__all__ = ["ACCURACY", "polish", "recover", "residuals"]

#: Default tolerance of the scaled stationarity and complementarity residuals.
DUAL_TOL = 1e-9
#: Largest estimated forward error (relative to ``max(1, |z|)``) of a solved member.
ACCURACY = 1e-6
#: ``cond(H)`` above which a member's accuracy is estimated (below it, ``cond(H) n eps`` is far under ACCURACY).
COND_CHECK = 1e6
_EPS = float(np.finfo(float).eps)


def _residuals_loop(H, A, f, lo, hi, Z, Y, out):  # pragma: no cover - compiled
    """Fill ``out[i] = (primal, dual, complementarity)`` of every member (see the module docstring)."""
    N, n = f.shape
    m = A.shape[1]
    v = np.empty(m)
    s = np.empty(m)
    r = np.empty(n)
    g_ = np.empty(n)
    for i in range(N):
        Hi = H[0] if H.shape[0] == 1 else H[i]
        Ai = A[0] if A.shape[0] == 1 else A[i]
        z = Z[i]
        y = Y[i]
        fin = True
        for a in range(n):
            if not np.isfinite(z[a]):
                fin = False
        for j in range(m):
            if not np.isfinite(y[j]):
                fin = False
        if not fin:
            out[i, 0] = np.inf
            out[i, 1] = np.inf
            out[i, 2] = np.inf
            continue
        D = 1.0
        for a in range(n):
            t = 0.0
            ta = 0.0
            for b in range(n):
                t += Hi[a, b] * z[b]
                ta += abs(Hi[a, b] * z[b])
            r[a] = t
            g_[a] = ta + abs(f[i, a])
        primal = 0.0
        for j in range(m):
            t = 0.0
            sc = 0.0
            for a in range(n):
                t += Ai[j, a] * z[a]
                sc += abs(Ai[j, a] * z[a])
            v[j] = t
            s[j] = max(1.0, sc)
            viol = max(t - hi[i, j], lo[i, j] - t, 0.0)
            primal = max(primal, viol / s[j])
        # stationarity: H z + f + A'y, relative to the size of its terms
        for a in range(n):
            t = 0.0
            ta = 0.0
            for j in range(m):
                if y[j] != 0.0:
                    t += Ai[j, a] * y[j]
                    ta += abs(Ai[j, a] * y[j])
            r[a] += f[i, a] + t
            D = max(D, g_[a] + ta)
        dual = 0.0
        for a in range(n):
            dual = max(dual, abs(r[a]) / D)
        comp = 0.0
        for j in range(m):
            if y[j] > 0.0:
                g = hi[i, j] - v[j] if np.isfinite(hi[i, j]) else np.inf
            elif y[j] < 0.0:
                g = v[j] - lo[i, j] if np.isfinite(lo[i, j]) else np.inf
            else:
                continue
            comp = max(comp, abs(y[j]) * abs(g) / (D * s[j]))
        out[i, 0] = primal
        out[i, 1] = dual
        out[i, 2] = comp


if njit is not None:
    _residuals_loop = njit(cache=True, nogil=True, error_model="numpy")(_residuals_loop)


def residuals(H, A, f, lo, hi, Z, Y) -> np.ndarray:
    """Return the residuals ``(primal, dual, complementarity)`` (N, 3) of answers ``Z`` (N, n), ``Y`` (N, m).

    ``H`` (n, n) or (N, n, n), ``A`` (m, n) or (N, m, n), ``f`` (N, n), ``lo``, ``hi`` (N, m); a member
    with a non-finite ``z`` or ``y`` gets infinite residuals.  Compiled with numba when available.
    """
    H = np.ascontiguousarray(H, dtype=float)
    A = np.ascontiguousarray(A, dtype=float)
    H3 = H if H.ndim == 3 else H[None]
    A3 = A if A.ndim == 3 else A[None]
    f, lo, hi = (np.ascontiguousarray(a, dtype=float) for a in (f, lo, hi))
    Z = np.ascontiguousarray(Z, dtype=float)
    Y = np.ascontiguousarray(Y, dtype=float)
    out = np.empty((f.shape[0], 3))
    if njit is not None:
        _residuals_loop(H3, A3, f, lo, hi, Z, Y, out)
        return out
    return _residuals_numpy(H3, A3, f, lo, hi, Z, Y)


def _residuals_numpy(H, A, f, lo, hi, Z, Y) -> np.ndarray:
    """Return the residuals of :func:`residuals` with numpy (no numba)."""
    with np.errstate(invalid="ignore", over="ignore"):
        Hz = np.einsum("kab,kb->ka", np.broadcast_to(H, (Z.shape[0], *H.shape[1:])), Z)
        Ab = np.broadcast_to(A, (Z.shape[0], *A.shape[1:]))
        v = np.einsum("kja,ka->kj", Ab, Z)
        s = np.maximum(1.0, np.einsum("kja,ka->kj", np.abs(Ab), np.abs(Z)))
        Yz = np.where(Y != 0, Y, 0.0)
        Aty = np.einsum("kja,kj->ka", Ab, Yz)
        primal = np.max(np.maximum(np.maximum(v - hi, lo - v), 0.0) / s, axis=1, initial=0.0)
        Hb = np.broadcast_to(H, (Z.shape[0], *H.shape[1:]))
        terms = (
            np.einsum("kab,kb->ka", np.abs(Hb), np.abs(Z)) + np.abs(f) + np.einsum("kja,kj->ka", np.abs(Ab), np.abs(Yz))
        )
        D = np.maximum(1.0, terms.max(1, initial=0.0))
        dual = np.abs(Hz + f + Aty).max(1, initial=0.0) / D
        gup = np.where(np.isfinite(hi), hi - v, np.inf)
        gdn = np.where(np.isfinite(lo), v - lo, np.inf)
        g = np.where(Y > 0, gup, np.where(Y < 0, gdn, 0.0))
        c = np.where(Y != 0, np.abs(Y) * np.abs(g), 0.0) / (D[:, None] * s)
        comp = np.max(c, axis=1, initial=0.0)
    out = np.column_stack([primal, dual, comp])
    bad = ~(np.isfinite(Z).all(1) & np.isfinite(Y).all(1))
    out[bad] = np.inf
    return out


def passes(res: np.ndarray, primal_tol: float, dual_tol: float) -> np.ndarray:
    """Whether residuals ``res`` (N, 3) are within the tolerances (NaN fails)."""
    return (res[:, 0] <= primal_tol) & (res[:, 1] <= dual_tol) & (res[:, 2] <= dual_tol)


def accurate(res: np.ndarray, cond: np.ndarray, n: int, cond_rows: np.ndarray | float = 0.0) -> np.ndarray:
    """Whether the estimated forward error is within :data:`ACCURACY`.

    The estimate is ``cond max(dual, n eps) + cond_rows max(primal, n eps)``: ``cond`` the condition
    number of the Hessian on the directions the active rows leave free (``cond(H)`` bounds it),
    ``cond_rows`` that of the active rows (0 when not known: the first check, where ``cond(H)`` is used).
    """
    eps = n * _EPS
    with np.errstate(invalid="ignore"):
        est = cond * np.maximum(res[:, 1], eps) + np.where(cond_rows > 0, cond_rows * np.maximum(res[:, 0], eps), 0.0)
    return est <= ACCURACY


# ---------------------------------------------------------------------------- the second try
def polish(H: np.ndarray, f: np.ndarray, A: np.ndarray, lo: np.ndarray, hi: np.ndarray,
           signs: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float] | None:  # fmt: skip
    """Solve the equality-constrained QP of the working set ``signs`` (m,) (+1 upper, -1 lower, 0 free).

    Null-space method on the SVD of the active rows ``A_W`` (rank-revealing: rows that depend on
    others contribute nothing): ``z = z_p + N w`` with ``A_W z_p = b_W`` (least squares) and
    ``w = -(N'HN)^-1 N'(H z_p + f)``; the multipliers from ``A_W' y_W = -(H z + f)`` (least squares).

    Returns
    -------
    tuple or None
        ``(z (n,), y (m,), cond(N'HN), cond(A_W))`` (1 and 0 where the null space or the active set is
        empty), or ``None`` when an active bound is infinite or a system is singular.
    """
    act = np.flatnonzero(signs)
    y = np.zeros(A.shape[0])
    if act.size == 0:
        c = float(_cond_spd(H))
        if not np.isfinite(c):
            return None
        return -np.linalg.solve(H, f), y, c, 0.0
    b = np.where(signs[act] > 0, hi[act], lo[act])
    if not np.isfinite(b).all():
        return None
    Aw = A[act]
    try:
        U, sv, Vt = np.linalg.svd(Aw, full_matrices=True)
    except np.linalg.LinAlgError:  # pragma: no cover - LAPACK's SVD does not fail on finite data
        return None
    rank = int(np.sum(sv > max(Aw.shape) * _EPS * (sv[0] if sv.size else 0.0)))
    if rank == 0:
        return None
    zp = Vt[:rank].T @ ((U[:, :rank].T @ b) / sv[:rank])
    Nb = Vt[rank:].T  # (n, n - rank)
    z = zp
    c_null = 1.0
    if Nb.shape[1]:
        red = Nb.T @ H @ Nb
        red = 0.5 * (red + red.T)
        c_null = float(_cond_spd(red))
        if not np.isfinite(c_null):
            return None
        z = zp + Nb @ np.linalg.solve(red, -(Nb.T @ (H @ zp + f)))
    g = -(H @ z + f)
    y[act] = U[:, :rank] @ ((Vt[:rank] @ g) / sv[:rank])
    return z, y, c_null, float(sv[0] / sv[rank - 1])


def _cond_spd(M: np.ndarray) -> float:
    w = np.linalg.eigvalsh(M)
    return float(w[-1] / w[0]) if w.size and w[0] > 0 else (1.0 if not w.size else float("inf"))


def feasible_lp(A: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool | None:
    """Whether ``lo <= A z <= hi`` has a solution (HiGHS LP); ``None`` when the LP solver gives no verdict."""
    from scipy.optimize import linprog

    up, dn = np.isfinite(hi), np.isfinite(lo)
    A_ub = np.vstack([A[up], -A[dn]])
    b_ub = np.concatenate([hi[up], -lo[dn]])
    n = A.shape[1]
    if A_ub.shape[0] == 0:
        return True
    try:
        res = linprog(np.zeros(n), A_ub=A_ub, b_ub=b_ub, bounds=[(None, None)] * n, method="highs")
    except (ValueError, RuntimeError):  # pragma: no cover - HiGHS refusing the data
        return None
    if res.status == 0:
        return True
    if res.status == 2:
        return False
    return None


def _daqp(H, f, A, lo, hi, primal_tol):
    """DAQP from a cold start: ``(z, y)`` or ``None``."""
    try:
        import daqp

        x, _, flag, info = daqp.solve(H, f, A, hi.copy(), lo.copy(), None, primal_tol=primal_tol)
    except Exception:  # any DAQP failure: no answer from it
        return None
    if flag not in (1, 2) or not np.isfinite(x).all():
        return None
    return np.asarray(x, dtype=float), np.asarray(info["lam"], dtype=float)


def _clarabel(H, f, A, lo, hi):
    """Clarabel (interior point; the ``solvers`` extra) through qpsolvers: ``(z, y)`` or ``None``."""
    try:
        import qpsolvers

        if "clarabel" not in qpsolvers.available_solvers:
            return None
        eq = lo == hi
        up, dn = np.isfinite(hi) & ~eq, np.isfinite(lo) & ~eq
        G = np.vstack([A[up], -A[dn]])
        h = np.concatenate([hi[up], -lo[dn]])
        import scipy.sparse as sp

        prob = qpsolvers.Problem(sp.csc_matrix(H), f, sp.csc_matrix(G) if G.size else None, h if G.size else None,
                                 sp.csc_matrix(A[eq]) if eq.any() else None, lo[eq] if eq.any() else None)  # fmt: skip
        with warnings.catch_warnings():  # qpsolvers reports Clarabel's non-solved statuses as warnings
            warnings.simplefilter("ignore")
            sol = qpsolvers.solve_problem(prob, solver="clarabel")
    except Exception:  # any failure of the optional solver: no answer from it
        return None
    if not sol.found or sol.x is None or not np.isfinite(sol.x).all():
        return None
    y = np.zeros(A.shape[0])
    zg = sol.z if sol.z is not None else np.zeros(int(up.sum() + dn.sum()))
    y[np.flatnonzero(up)] += zg[: int(up.sum())]
    y[np.flatnonzero(dn)] -= zg[int(up.sum()) :]
    if eq.any() and sol.y is not None:
        y[np.flatnonzero(eq)] += sol.y
    return np.asarray(sol.x, dtype=float), y


def _signs(A, lo, hi, z, y) -> np.ndarray:
    """Return the active set an approximate answer names: rows near a bound with a multiplier of that sign."""
    v = A @ z
    s = np.maximum(1.0, np.abs(A) @ np.abs(z))
    ys = max(1.0, float(np.abs(y).max(initial=0.0)))
    at_hi = np.isfinite(hi) & (np.abs(hi - v) <= 1e-7 * s) & (y > 1e-9 * ys)
    at_lo = np.isfinite(lo) & (np.abs(v - lo) <= 1e-7 * s) & (y < -1e-9 * ys)
    eq = np.isfinite(lo) & (lo == hi)
    return np.where(at_hi | (eq & (y >= 0)), 1, np.where(at_lo | (eq & (y < 0)), -1, 0)).astype(np.int8)


def recover(
    H: np.ndarray, f: np.ndarray, A: np.ndarray, lo: np.ndarray, hi: np.ndarray, signs: np.ndarray | None,
    primal_tol: float, dual_tol: float, cond: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, str] | None:  # fmt: skip
    """Return a checked answer ``(z, y, residuals (3,), how)`` of one member, or ``None``.

    Tried in order, each until one passes the residual checks with an estimated forward error within
    :data:`ACCURACY` (:func:`accurate`, with the conditioning of the polished active set): the polish
    of the first solver's working set ``signs`` (when given); DAQP from a cold start, polished, then as
    it is; Clarabel (when installed), polished, then as it is.  ``cond`` is ``cond(H)``, the estimate
    of an answer that is not polished.
    """
    n = H.shape[0]

    def check(z, y, c_null, c_rows):
        res = residuals(H, A, f[None], lo[None], hi[None], z[None], y[None])
        good = passes(res, primal_tol, dual_tol)[0] and accurate(res, np.array([c_null]), n, c_rows)[0]
        return (z, y, res[0]) if good else None

    def polished(sg):
        got = polish(H, f, A, lo, hi, sg)
        return (got, check(*got)) if got is not None else (None, None)

    if signs is not None and np.any(signs):
        _, got = polished(signs)
        if got is not None:
            return (*got, "polish")
    tries = (("daqp", lambda: _daqp(H, f, A, lo, hi, primal_tol)), ("clarabel", lambda: _clarabel(H, f, A, lo, hi)))
    for name, solve in tries:
        raw = solve()
        if raw is None:
            continue
        pol, got = polished(_signs(A, lo, hi, *raw))
        if got is not None:
            return (*got, f"{name}+polish")
        c_null, c_rows = (pol[2], pol[3]) if pol is not None else (cond, 0.0)
        got = check(raw[0], raw[1], c_null, c_rows)
        if got is not None:
            return (*got, name)
    return None
