"""Compiled passes of the team RTI step's QP building and update (:mod:`~dmpc.controllers.nmpc.team_rti`).

Each Gauss-Newton sweep of :class:`~dmpc.controllers.nmpc.team_rti.TeamRTI` builds, for its ``k`` members, the
condensed QP of diagonal weights and applies its solution.  The numpy form of that arithmetic is a dozen batched
calls per sweep, each a pass over the team's arrays; the functions here make it three passes, one loop over the
members each, with the same arithmetic per entry:

- :func:`qp_vectors`: the scaled prediction ``X = G' diag(sqrt(2 w))`` (the factor of the Hessian's
  ``2 G' W G = X X'``, whose product stays BLAS's: numpy's ``X @ X'``), the free response ``a``, the
  gradient ``f`` and the bounds ``lo``, ``hi`` of the input boxes and rate rows;
- :func:`add_pattern`: ``H += 2 W_u`` over the nonzero entries of ``2 W_u`` (the other entries would gain
  exactly ``0.0``);
- :func:`apply_steps`: the predicted states, the clipped inputs and the step inf-norms of the members whose QP
  was solved.

Sparse constant matrices enter in CSR form (:func:`csr`), their nonzeros in column order: every sum is the sum
of the dense product's nonzero terms, in the dense product's order (its zero terms add exactly ``0.0``).
Without numba (``DMPC_NO_NUMBA``, or numba missing) the functions run as plain Python (slow, same numbers).
"""

from __future__ import annotations

import numpy as np

from solvers.kernel import AVAILABLE

__all__ = ["add_pattern", "apply_steps", "combine_references", "csr", "feasible_inputs", "model_costs", "qp_vectors"]


def csr(M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the nonzeros of ``M`` (r, c) row by row: ``(indptr (r+1,), columns, values)``, columns ascending."""
    M = np.asarray(M, dtype=float)
    rows, cols = np.nonzero(M)  # row-major order: each row's columns ascending
    indptr = np.zeros(M.shape[0] + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=M.shape[0]), out=indptr[1:])
    return indptr, cols.astype(np.int64), np.ascontiguousarray(M[rows, cols])


def qp_vectors(Gt, Xb, w, b, Ub, up, fu0, WuT_p, WuT_j, WuT_x, Dr_p, Dr_j, Dr_x, rate_rows, u_lo, u_hi, du_lo,
               du_hi, X, a, f, lo, hi):  # pragma: no cover - compiled  # fmt: skip
    """Write the scaled prediction, free response, gradient and bounds of ``k`` members' QPs.

    Parameters
    ----------
    Gt : numpy.ndarray, shape (k, nU + 1, 3 Hp)
        Per member ``G'`` (rows ``:nU``) and the states' change at ``dU = 0`` (row ``nU``).
    Xb : numpy.ndarray, shape (k, Hp + 1, 3)
        Linearisation states.
    w : numpy.ndarray, shape (k, 3 Hp)
        Diagonal state weights (``>= 0``).
    b : numpy.ndarray, shape (k, 3 Hp)
        ``W`` times the reference (plus the consistency target's term).
    Ub : numpy.ndarray, shape (k, nU)
        Linearisation inputs.
    up : numpy.ndarray, shape (k, 2)
        Previous inputs.
    fu0 : numpy.ndarray, shape (k, nU)
        The gradient's terms that do not depend on the point.
    WuT_p, WuT_j, WuT_x
        ``W_u'`` in CSR form (:func:`csr`): ``(U W_u)_j`` sums row ``j`` of ``W_u'``.
    Dr_p, Dr_j, Dr_x
        The rate rows of the difference matrix ``D`` in CSR form.
    rate_rows : numpy.ndarray of int, shape (nr,)
        Their rows in ``D`` (the rows ``< 2`` subtract ``u(k-1)``).
    u_lo, u_hi : numpy.ndarray, shape (nU,)
    du_lo, du_hi : numpy.ndarray, shape (nr,)
        Input and rate bounds.
    X : numpy.ndarray, shape (k, nU + 1, 3 Hp)
        Output: ``Gt diag(sqrt(2 w))`` (its last row unused; the Hessian is ``X[:, :nU] X[:, :nU]' + 2 W_u``).
    a : numpy.ndarray, shape (k, 3 Hp)
        Output: the states at ``dU = 0``, ``Xb[:, 1:] + c``.
    f : numpy.ndarray, shape (k, nU)
        Output: ``2 (G' (w a - b) + U W_u) + fu0``.
    lo, hi : numpy.ndarray, shape (k, nU + nr)
        Output: the input boxes' rows ``u_lo - U``, ``u_hi - U``, then the rate rows' ``du_lo - D U``,
        ``du_hi - D U`` (``D U`` with ``u(k-1)`` subtracted from its first two rows).
    """
    k = Gt.shape[0]
    nU = Gt.shape[1] - 1
    nx = Gt.shape[2]
    nr = rate_rows.shape[0]
    sw = np.empty(nx)
    r = np.empty(nx)
    Gr = np.empty(nU)
    for i in range(k):
        Gi = Gt[i]
        Xi = X[i]
        for c in range(nx):
            wc = w[i, c]
            sw[c] = np.sqrt(2.0 * wc)
            ac = Xb[i, 1 + c // 3, c % 3] + Gi[nU, c]
            a[i, c] = ac
            r[c] = wc * ac - b[i, c]
        for j in range(nU + 1):
            for c in range(nx):
                Xi[j, c] = Gi[j, c] * sw[c]
        Ui = Ub[i]
        # G' r: four rows' sums at a time (each in its own order, c ascending; the four chains overlap)
        j = 0
        while j + 3 < nU:
            g0, g1, g2, g3 = Gi[j], Gi[j + 1], Gi[j + 2], Gi[j + 3]
            t0 = t1 = t2 = t3 = 0.0
            for c in range(nx):
                rc = r[c]
                t0 += g0[c] * rc
                t1 += g1[c] * rc
                t2 += g2[c] * rc
                t3 += g3[c] * rc
            Gr[j], Gr[j + 1], Gr[j + 2], Gr[j + 3] = t0, t1, t2, t3
            j += 4
        while j < nU:
            t = 0.0
            for c in range(nx):
                t += Gi[j, c] * r[c]
            Gr[j] = t
            j += 1
        for j in range(nU):
            t = Gr[j]
            s = 0.0
            for q in range(WuT_p[j], WuT_p[j + 1]):
                s += Ui[WuT_j[q]] * WuT_x[q]
            f[i, j] = 2.0 * (t + s) + fu0[i, j]
            lo[i, j] = u_lo[j] - Ui[j]
            hi[i, j] = u_hi[j] - Ui[j]
        for q in range(nr):
            d = 0.0
            for p in range(Dr_p[q], Dr_p[q + 1]):
                d += Dr_x[p] * Ui[Dr_j[p]]
            row = rate_rows[q]
            if row < 2:
                d -= up[i, row]
            lo[i, nU + q] = du_lo[q] - d
            hi[i, nU + q] = du_hi[q] - d


def add_pattern(H, P_p, P_j, P_x):  # pragma: no cover - compiled
    """``H[i] += P`` for every member of ``H`` (k, n, n), over the nonzeros of ``P`` (CSR form, :func:`csr`)."""
    for i in range(H.shape[0]):
        Hi = H[i]
        for row in range(P_p.shape[0] - 1):
            for q in range(P_p[row], P_p[row + 1]):
                Hi[row, P_j[q]] += P_x[q]


def apply_steps(Gt, a, x0, Ub, z, fs, to, u_lower, u_upper, Xl, Un, norm):  # pragma: no cover - compiled
    """Apply the QP solutions ``z[fs]`` of members ``fs`` (of the sweep's ``k``) to the iterates' rows ``to``.

    Parameters
    ----------
    Gt : numpy.ndarray, shape (k, nU + 1, 3 Hp)
        ``G'`` per member (rows ``:nU``).
    a : numpy.ndarray, shape (k, 3 Hp)
        States at ``dU = 0``.
    x0 : numpy.ndarray, shape (k, 3)
        Measured poses.
    Ub : numpy.ndarray, shape (k, Hp, 2)
        Linearisation inputs.
    z : numpy.ndarray, shape (k, nU)
        Input steps ``dU``.
    fs, to : numpy.ndarray of int, shape (q,)
        Members applied (rows of the sweep's arrays) and their rows in ``Xl``, ``Un``, ``norm``.
    u_lower, u_upper : numpy.ndarray, shape (2,)
        Input bounds per stage.
    Xl : numpy.ndarray, shape (n, Hp + 1, 3)
        Output: ``x0`` then ``a + G dU`` (the QP's predicted states).
    Un : numpy.ndarray, shape (n, Hp, 2)
        Output: ``clip(U + dU, u_lower, u_upper)``.
    norm : numpy.ndarray, shape (n,)
        Output: ``max |dU|``.
    """
    nU = Gt.shape[1] - 1
    nx = Gt.shape[2]
    Hp = Ub.shape[1]
    acc = np.empty(nx)
    for e in range(fs.shape[0]):
        i = fs[e]
        o = to[e]
        Gi = Gt[i]
        zi = z[i]
        for c in range(nx):
            acc[c] = 0.0
        for j in range(nU):
            d = zi[j]
            for c in range(nx):
                acc[c] += d * Gi[j, c]
        for c in range(3):
            Xl[o, 0, c] = x0[i, c]
        for c in range(nx):
            Xl[o, 1 + c // 3, c % 3] = a[i, c] + acc[c]
        m = 0.0
        for s in range(Hp):
            for c in range(2):
                d = zi[2 * s + c]
                v = Ub[i, s, c] + d
                v = max(v, u_lower[c])
                Un[o, s, c] = min(v, u_upper[c])
                m = max(m, abs(d))
        norm[o] = m


def model_costs(X, U, ref, ur, up, own, cw, rows, wd, rd, sd, J):  # pragma: no cover - compiled
    """Write the NLP costs ``J`` (k,) of points ``X`` (k, Hp+1, 3), ``U`` (k, Hp, 2) of members ``rows`` (k,).

    Diagonal weights ``wd`` (3 Hp,), ``rd``, ``sd`` (2 Hp,): ``sum wd e^2 + sum rd (U - u_ref)^2 + sum sd dU^2
    + cw sum |p - own|^2`` with ``e = X_1.. - ref``, ``dU`` the input changes from ``up`` and ``p`` the positions
    ``X_1 .. X_{Hp-1}`` (the cost of ``TeamRTI._cost``); ``ref``, ``ur``, ``up``, ``own``, ``cw`` are read at ``rows``.
    """
    Hp = U.shape[1]
    for e in range(X.shape[0]):
        i = rows[e]
        se = 0.0
        for t in range(Hp):
            for c in range(3):
                d = X[e, 1 + t, c] - ref[i, t, c]
                se += d * wd[3 * t + c] * d
        su = 0.0
        sd_ = 0.0
        for t in range(Hp):
            for c in range(2):
                u = U[e, t, c]
                d = u - ur[i, t, c]
                su += d * rd[2 * t + c] * d
                d = u - (U[e, t - 1, c] if t > 0 else up[i, c])
                sd_ += d * sd[2 * t + c] * d
        sp = 0.0
        for t in range(Hp - 1):
            for c in range(2):
                d = X[e, 1 + t, c] - own[i, t, c]
                sp += d * d
        J[e] = se + su + sd_ + cw[i] * sp


def feasible_inputs(U, up, rows, u_lower, u_upper, du_lower, du_upper, rates, tol, ok):  # pragma: no cover - compiled
    """Write whether inputs ``U`` (k, Hp, 2) of members ``rows`` meet the input boxes and rates from ``up``, to ``tol``.

    ``u_lower``, ``u_upper``, ``du_lower``, ``du_upper`` (2,) per stage (infinite: no bound), the rates checked
    where ``rates`` (some rate is bounded); the comparisons of ``RTISolver.feasible`` (NaN fails).
    """
    Hp = U.shape[1]
    for e in range(U.shape[0]):
        i = rows[e]
        good = True
        for t in range(Hp):
            for c in range(2):
                u = U[e, t, c]
                d = u - (U[e, t - 1, c] if t > 0 else up[i, c])
                if not (u >= u_lower[c] - tol and u <= u_upper[c] + tol):
                    good = False
                if rates and not (d >= du_lower[c] - tol and d <= du_upper[c] + tol):
                    good = False
        ok[e] = good


def combine_references(
    P, C, pose, e_row, e_col, e_w, off_w, off_of, own_off, x, R, heard, headings
):  # pragma: no cover
    """Write the weighted averages of the agents' sources into ``R`` (n, Hp, 3): ``TeamRTI._references``'s sums.

    Edges ``q`` (``e_row`` ascending: each agent's edges one contiguous run) carry weight ``e_w[q]`` from column
    ``e_col[q]`` of the sources' positions ``P`` (M, Hp, 2), heading vectors ``C`` (M, Hp, 2) and "has headings"
    ``pose`` (M,); ``off_w[q] * off_of[q]`` (zero without a formation offset) is each edge's term of
    ``sum_j a_ij delta_j``.  Per agent ``i`` heard (a nonzero total weight, ``heard[i]``): the positions
    ``(sum w P - sum w delta) / sum w + own_off[i]``; where a source has headings (``headings[i]``) the heading
    of ``sum w C``, unwrapped along the horizon (``numpy.unwrap``) and moved by whole turns next to ``x[i, 2]``.
    Other rows of ``R`` are left as they are; the sums run in edge order, as ``numpy.add.reduceat`` and
    ``numpy.bincount`` take them.
    """
    n, Hp = R.shape[0], R.shape[1]
    E = e_row.shape[0]
    pos = np.empty((Hp, 2))
    cs = np.empty((Hp, 2))
    th = np.empty(Hp)
    q = 0
    two_pi = 2.0 * np.pi
    for i in range(n):
        heard[i] = False
        headings[i] = False
        if q >= E or e_row[q] != i:
            continue
        total = 0.0
        sh0 = 0.0
        sh1 = 0.0
        first = True
        while q < E and e_row[q] == i:
            j = e_col[q]
            w = e_w[q]
            if pose[j]:
                headings[i] = True
            for t in range(Hp):
                for c in range(2):
                    if first:
                        pos[t, c] = w * P[j, t, c]
                        cs[t, c] = w * C[j, t, c]
                    else:
                        pos[t, c] += w * P[j, t, c]
                        cs[t, c] += w * C[j, t, c]
            first = False
            total += w
            sh0 += off_w[q] * off_of[q, 0]
            sh1 += off_w[q] * off_of[q, 1]
            q += 1
        if total == 0.0:
            continue
        heard[i] = True
        for t in range(Hp):
            R[i, t, 0] = (pos[t, 0] - sh0) / total + own_off[i, 0]
            R[i, t, 1] = (pos[t, 1] - sh1) / total + own_off[i, 1]
        if not headings[i]:
            continue
        for t in range(Hp):
            th[t] = np.arctan2(cs[t, 1], cs[t, 0])
        # numpy.unwrap (discont = pi, period = 2 pi): the running sum of the corrections of the steps
        correction = 0.0
        R[i, 0, 2] = th[0]
        for t in range(1, Hp):
            dd = th[t] - th[t - 1]
            ddmod = np.mod(dd + np.pi, two_pi) - np.pi
            if ddmod == -np.pi and dd > 0:
                ddmod = np.pi
            fix = ddmod - dd
            if abs(dd) < np.pi:
                fix = 0.0
            correction += fix
            R[i, t, 2] = th[t] + correction
        turn = two_pi * np.round((R[i, 0, 2] - x[i, 2]) / two_pi)
        for t in range(Hp):
            R[i, t, 2] = R[i, t, 2] - turn


if AVAILABLE:
    from numba import njit

    # "contract" only (FMA): every sum keeps its order (no reassociation)
    _jit = njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
    qp_vectors = _jit(qp_vectors)
    add_pattern = _jit(add_pattern)
    apply_steps = _jit(apply_steps)
    model_costs = _jit(model_costs)
    feasible_inputs = _jit(feasible_inputs)
    # no fast-math: the references' sums, quotients and headings are numpy's operations, one by one
    combine_references = njit(cache=True, nogil=True, error_model="numpy")(combine_references)
