"""The per-member kernel's column-ordered Cholesky factor and its sparse fast check against dense references.

``solvers.kernel._factor`` (column by column, four rows at a time) must give the factor numpy computes (and a
plain row-by-row factor) within rounding, with its transpose mirrored in the upper triangle; ``_check_member``
runs its products over the nonzeros of the rows ``_exact_rows`` marks, and must give the residuals of the dense
products (the check before it) bit for bit, NaN and infinities included.  The warm start's rows of
``K = A H^-1 A'`` and ``z0 = -H^-1 f``, computed ahead four substitutions at a time (``_warm_columns``,
``_factor_solve4``), are numpy's solves within rounding, and those of one substitution each (``_column``,
``_factor_solve``) within rounding.
"""

from __future__ import annotations

import numpy as np
import pytest

from solvers import kernel

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="needs numba")

if kernel.AVAILABLE:
    from numba import njit

    _flags = dict(cache=False, nogil=True, error_model="numpy", fastmath={"reassoc", "contract"})

    @njit(**_flags)
    def _factor_by_rows(H, n, L, rinv):  # pragma: no cover - compiled
        """A plain row-by-row factor (one sum per entry, as written): a second reference."""
        for a in range(n):
            for b in range(a + 1):
                s = H[a, b]
                for c in range(b):
                    s -= L[a, c] * L[b, c]
                if a == b:
                    if s <= 0.0:
                        return False
                    d = np.sqrt(s)
                    L[a, a] = d
                    rinv[a] = 1.0 / d
                else:
                    L[a, b] = s * rinv[b]
        return True

    @njit(**_flags)
    def _sparse_check(Hi, Ai, Ap, Aj, Ax, exact, fi, loi, hii, z, y, W, k, primal_tol, dual_limit, comp_tol, v, r,
                      out):  # pragma: no cover  # fmt: skip
        return kernel._check_member(Hi, Ai, Ap, Aj, Ax, exact, fi, loi, hii, z, y, W, k, primal_tol, dual_limit,
                                    comp_tol, v, r, out)  # fmt: skip


def _spd(rng: np.random.Generator, n: int, shift: float = 1e-3) -> np.ndarray:
    M = rng.standard_normal((n, n))
    H = M @ M.T + shift * np.eye(n)
    return 0.5 * (H + H.T)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 8, 9, 16, 17, 31, 40, 41, 65])
def test_factor_by_columns_is_the_cholesky_factor_with_its_transpose_mirrored(n: int) -> None:
    """Sizes around the blocks of four rows: the factor within rounding of numpy's and of the row-by-row one."""
    rng = np.random.default_rng(n)
    for trial in range(20):
        H = _spd(rng, n, shift=10.0 ** -rng.integers(0, 8))
        L1, r1 = np.full((n, n), np.nan), np.zeros(n)  # every entry written: no NaN left
        L2, r2 = np.zeros((n, n)), np.zeros(n)
        assert kernel._factor(H, n, L1, r1) and _factor_by_rows(H, n, L2, r2)
        assert np.array_equal(L1, L1.T), (n, trial)  # the upper triangle is the lower one's transpose
        low = np.tril(L1)
        ref = np.linalg.cholesky(H)  # an independent factorisation: the same factor within rounding
        scale = np.abs(ref).max()
        assert np.allclose(low, ref, rtol=1e-8, atol=1e-8 * scale), (n, trial)
        assert np.allclose(low, L2, rtol=1e-8, atol=1e-8 * scale), (n, trial)
        assert np.array_equal(r1, 1.0 / np.diag(L1))
        assert np.abs(low @ low.T - H).max() <= 1e-12 * np.abs(H).max() * n, (n, trial)  # it reproduces H


@pytest.mark.parametrize("n", [1, 4, 20])
def test_factor_by_columns_refuses_what_is_not_positive_definite(n: int) -> None:
    rng = np.random.default_rng(3)
    H = _spd(rng, n)
    H[n - 1, n - 1] = -1.0  # the last pivot goes negative
    assert not kernel._factor(H, n, np.zeros((n, n)), np.zeros(n))
    assert not _factor_by_rows(H, n, np.zeros((n, n)), np.zeros(n))
    Z = np.zeros((n, n))  # a zero first pivot
    assert not kernel._factor(Z, n, np.zeros((n, n)), np.zeros(n))


def _csr(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    m, n = A.shape
    Ap, Aj, Ax = np.zeros(m + 1, dtype=np.int64), np.zeros(m * n, dtype=np.int64), np.zeros(m * n)
    kernel._csr(A, Ap, Aj, Ax)
    exact = np.zeros(m, dtype=np.bool_)
    kernel._exact_rows(Ap, Ax, exact)
    return Ap, Aj, Ax, exact


def test_exact_rows_marks_single_entries_and_pairs_of_unit_magnitude_only() -> None:
    A = np.array([[0.0, 0.0, 0.0],  # no entry
                  [0.0, 0.3, 0.0],  # one entry, any value
                  [1.0, 0.0, -1.0],  # two of magnitude 1
                  [-1.0, -1.0, 0.0],
                  [1.0, 0.0, 2.0],  # two, one not of magnitude 1: its rounding depends on the order
                  [1.0, 1.0, 1.0]])  # fmt: skip
    assert _csr(A)[3].tolist() == [True, True, True, True, False, False]


def _constraint_rows(rng: np.random.Generator, n: int, m: int) -> np.ndarray:
    """Rows of every kind: unit boxes, rate rows (two unit entries), single scaled entries, dense rows."""
    A = np.zeros((m, n))
    for r in range(m):
        kind = r % 4
        if kind == 0:
            A[r, rng.integers(n)] = 1.0
        elif kind == 1 and n > 1:
            a, b = rng.choice(n, 2, replace=False)
            A[r, a], A[r, b] = rng.choice([1.0, -1.0]), rng.choice([1.0, -1.0])
        elif kind == 2:
            A[r, rng.integers(n)] = rng.standard_normal() * 10.0 ** rng.integers(-3, 4)
        else:
            A[r] = rng.standard_normal(n) * (rng.random(n) < 0.5)
    return A


@pytest.mark.parametrize("special", ["finite", "nan_z", "inf_z", "inf_y", "nan_y", "tiny"])
def test_sparse_check_gives_the_residuals_of_the_dense_products(special: str) -> None:
    rng = np.random.default_rng(["finite", "nan_z", "inf_z", "inf_y", "nan_y", "tiny"].index(special))
    for trial in range(40):
        n = int(rng.integers(1, 30))
        m = int(rng.integers(1, 50))
        A = _constraint_rows(rng, n, m)
        Ap, Aj, Ax, exact = _csr(A)
        H = _spd(rng, n)
        f = rng.standard_normal(n)
        z = rng.standard_normal(n) * 10.0 ** rng.integers(-2, 3, size=n)
        if special == "tiny":  # products that underflow, and exact zeros
            z *= 1e-300
            z[rng.random(n) < 0.3] = 0.0
        lo = rng.standard_normal(m) - 1.0
        hi = lo + rng.random(m) * 3.0
        lo[rng.random(m) < 0.2] = -np.inf
        hi[rng.random(m) < 0.2] = np.inf
        k = int(rng.integers(0, min(n, m) + 1))
        W = rng.choice(m, k, replace=False).astype(np.int64)
        y = np.zeros(m)
        y[W] = rng.standard_normal(k)
        if special == "nan_z":
            z[rng.integers(n)] = np.nan
        elif special == "inf_z":
            z[rng.integers(n)] = np.inf
        elif special in ("inf_y", "nan_y") and k:
            y[W[rng.integers(k)]] = np.inf if special == "inf_y" else np.nan
        tols = (1e-9, 1e-6, 1e-6) if trial % 2 else (1.0, 1e3, 1e3)  # both outcomes of the check
        out1, out2 = np.empty(3), np.empty(3)
        ok1 = _sparse_check(H, A, Ap, Aj, Ax, exact, f, lo, hi, z, y, W, k, *tols, np.empty(m), np.empty(n), out1)
        dense = np.zeros(m, dtype=np.bool_)  # no row marked: every product over all n entries (the check before)
        ok2 = _sparse_check(H, A, Ap, Aj, Ax, dense, f, lo, hi, z, y, W, k, *tols, np.empty(m), np.empty(n), out2)
        assert ok1 == ok2 and out1.tobytes() == out2.tobytes(), (special, trial, out1, out2)


def test_solve_batch_answers_are_the_kkt_points_with_unit_and_rate_rows() -> None:
    """The batch kernel with per-member Hessians on the team RTI's row structure: KKT conditions hold."""
    rng = np.random.default_rng(11)
    N, n = 30, 12
    A = np.vstack([np.eye(n), (np.eye(n) - np.eye(n, k=-2))[2:]])
    m = A.shape[0]
    H = np.stack([_spd(rng, n, 0.5) for _ in range(N)])
    f = rng.standard_normal((N, n)) * 4.0
    lo = -np.ones((N, m)) * rng.random((N, 1))
    hi = np.ones((N, m)) * rng.random((N, 1))
    sol = kernel.solve_batch(H, f, A, lo, hi)
    assert sol.found.all()
    res = kernel.kkt_residuals(H, f, A, lo, hi, sol.z, sol.y)
    for key in ("stationarity", "primal", "dual", "complementarity"):
        assert res[key].max() <= 1e-8, key


@pytest.mark.parametrize("n", [3, 8, 13])
def test_warm_started_batch_with_working_sets_of_every_size_is_daqps_answer(n: int) -> None:
    """Warm sets of 0 to n rows (groups of four solves and every remainder): DAQP's answers and the KKT points."""
    rng = np.random.default_rng(40 + n)
    N = 48
    A = np.vstack([np.eye(n), (np.eye(n) - np.eye(n, k=-2))[2:]])
    m = A.shape[0]
    H = np.stack([_spd(rng, n, 0.5) for _ in range(N)])
    f = rng.standard_normal((N, n)) * rng.uniform(0.5, 8.0, size=(N, 1))  # from no active row to many
    lo = -np.ones((N, m)) * rng.uniform(0.05, 1.0, size=(N, 1))
    hi = np.ones((N, m)) * rng.uniform(0.05, 1.0, size=(N, 1))
    cold = kernel.solve_batch(H, f, A, lo, hi, engine="numba")
    assert cold.found.all()
    sizes = set(np.count_nonzero(cold.working, axis=1).tolist())
    assert len(sizes) >= 3, sizes  # warm sets of several sizes below
    f2 = f + 0.05 * rng.standard_normal((N, n))  # the next problem: nearly the same active rows
    warm = kernel.solve_batch(H, f2, A, lo, hi, working=cold.working, engine="numba")
    ref = kernel.solve_batch(H, f2, A, lo, hi, engine="daqp-loop")  # an independent solver
    assert warm.found.all() and ref.found.all()
    assert np.allclose(warm.z, ref.z, rtol=1e-7, atol=1e-8)
    res = kernel.kkt_residuals(H, f2, A, lo, hi, warm.z, warm.y)
    for key in ("stationarity", "primal", "dual", "complementarity"):
        assert res[key].max() <= 1e-8, key


def _factor_of(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = H.shape[0]
    L, rinv = np.zeros((n, n)), np.zeros(n)
    assert kernel._factor(H, n, L, rinv)
    return L, rinv


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 16, 40, 63])
def test_four_substitutions_are_numpys_solves(n: int) -> None:
    """``_factor_solve4``: each column numpy's solve (and the single ``_factor_solve``'s) within rounding."""
    rng = np.random.default_rng(100 + n)
    for _ in range(20):
        H = _spd(rng, n, shift=10.0 ** -rng.integers(0, 4))
        L, rinv = _factor_of(H)
        B = rng.standard_normal((n, 4))
        first = rng.integers(0, n + 1, size=4).astype(np.int64)  # a column may be all zero (first = n)
        for u in range(4):
            B[: first[u], u] = 0.0
        O = np.full((n, 4), np.nan)
        kernel._factor_solve4(L, rinv, n, B, O, first)
        ref = np.linalg.solve(H, B)  # an independent solve
        scale = max(np.abs(ref).max(), 1e-300)
        assert np.allclose(O, ref, rtol=1e-7, atol=1e-9 * scale)
        for u in range(4):
            single = np.empty(n)
            kernel._factor_solve(L, rinv, n, B[:, u].copy(), single, int(first[u]))
            assert np.allclose(O[:, u], single, rtol=1e-7, atol=1e-9 * scale)
            if first[u] == n:
                assert not O[:, u].any()  # a zero right-hand side: a zero solution


def test_warm_columns_are_the_rows_of_a_hinv_at_and_z0() -> None:
    """The rows of K = A H^-1 A' computed ahead for the warm start: those of ``_column``, and numpy's within rounding."""
    rng = np.random.default_rng(21)
    n = 12
    A = np.vstack([np.eye(n), (np.eye(n) - np.eye(n, k=-2))[2:], rng.standard_normal((3, n))])
    m = A.shape[0]
    Ap, Aj, Ax, _ = _csr(A)
    for trial in range(30):
        H = _spd(rng, n, 0.5)
        L, rinv = _factor_of(H)
        f = rng.standard_normal(n)
        work = rng.integers(-1, 2, size=m).astype(np.int8) * (rng.random(m) < 0.4)
        lo, hi = -np.ones(m), np.ones(m)
        lo[rng.random(m) < 0.2] = -np.inf  # a warm row whose bound is infinite is not read
        hi[rng.random(m) < 0.2] = np.inf
        K1, have1 = np.full((m, m), np.nan), np.zeros(m, dtype=np.bool_)
        z0 = np.empty(n)
        kernel._warm_columns(K1, have1, L, rinv, A, Ap, Aj, Ax, -f, z0, work, lo, hi, np.empty(m, dtype=np.int64),
                             np.empty(n), np.empty((n, 4)), np.empty((n, 4)), np.empty(4, dtype=np.int64))  # fmt: skip
        expected = [j for j in range(m) if work[j] and np.isfinite(hi[j] if work[j] > 0 else lo[j])][:n]
        assert np.flatnonzero(have1).tolist() == expected, trial
        z_np = np.linalg.solve(H, -f)  # independent solves
        assert np.allclose(z0, z_np, rtol=1e-8, atol=1e-10 * np.abs(z_np).max())
        z_ref = np.empty(n)
        kernel._factor_solve(L, rinv, n, -f, z_ref)
        assert np.allclose(z0, z_ref, rtol=1e-10, atol=1e-13 * np.abs(z_ref).max())
        K2, have2 = np.full((m, m), np.nan), np.zeros(m, dtype=np.bool_)
        Kd = A @ np.linalg.solve(H, A.T)
        for j in expected:
            kernel._column(K2, have2, L, rinv, A, Ap, Aj, Ax, j, np.empty(n))
            assert np.allclose(K1[j], K2[j], rtol=1e-10, atol=1e-13 * np.abs(Kd).max())
            assert np.allclose(K1[j], Kd[j], rtol=1e-8, atol=1e-8 * np.abs(Kd).max())
        assert np.isnan(K1[~have1]).all()  # rows not in the warm set are not written
