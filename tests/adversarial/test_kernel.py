"""The batched QP solvers under attack: "solved" only for right answers, a failure reported, never a wrong success.

Solvers: ``solvers.kernel.solve_batch`` (the compiled kernel, shared and per-member ``H``; the DAQP
loop), ``solvers.kernel.SharedKernel`` and ``solvers.batched.BatchedQP`` (kernel and numpy engines).
References, independent of the code under test:

- **Clarabel** (interior point), called directly with tight tolerances;
- the **KKT conditions** written out here in numpy (``_kkt``), with their own scaling;
- a **linear program** on the constraints alone (HiGHS through ``scipy.optimize.linprog``) for
  feasibility;
- where the kernel and Clarabel disagree (Clarabel is not exact either: it misses optima with
  ``|z| ~ 1e9`` by ~1e-6 relative), the **exact** optimum of the kernel's active set, solved in rational
  arithmetic and accepted only if it satisfies the KKT conditions.

Properties (hypothesis, derandomised): on random convex QPs and on degenerate ones (duplicate and
zero rows, equality rows, scales from 1e-6 to 1e6, ``cond(H)`` up to 1e12, infeasible constraint
sets), a member reported ``"solved"`` satisfies the KKT conditions and is within 1e-6 (relative to
``max(1, |z|)``) of Clarabel wherever Clarabel solves the problem; a member reported
``"infeasible"`` has infeasible constraints; a problem whose constraints are infeasible (Clarabel's
verdict, confirmed by the LP: Clarabel also calls some ill-conditioned feasible problems infeasible)
is never solved.
"""

from __future__ import annotations

from fractions import Fraction as Fr

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from solvers import kernel
from solvers.batched import BatchedQP
from solvers.errors import QPError
from solvers.kernel import SharedKernel, solve_batch

clarabel = pytest.importorskip("clarabel")

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba not available")

PROPS = settings(derandomize=True, deadline=None, max_examples=120,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])  # fmt: skip
#: Agreement with the reference, relative to max(1, |z|).
AGREE = 1e-6


# ----------------------------------------------------------------------------- references
def _clarabel(H, f, A, lo, hi):
    """Clarabel on ``min 0.5 z'Hz + f'z s.t. lo <= Az <= hi``: ``(status, z)``."""
    eq = np.isfinite(lo) & (lo == hi)
    up = np.isfinite(hi) & ~eq
    dn = np.isfinite(lo) & ~eq
    M = np.vstack([A[eq], A[up], -A[dn]]) if A.size else np.zeros((0, H.shape[0]))
    b = np.concatenate([lo[eq], hi[up], -lo[dn]])
    cones = []
    if eq.sum():
        cones.append(clarabel.ZeroConeT(int(eq.sum())))
    if up.sum() + dn.sum():
        cones.append(clarabel.NonnegativeConeT(int(up.sum() + dn.sum())))
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-10
    s.max_iter = 400
    sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(H)), f, sp.csc_matrix(M), b, cones, s).solve()
    return str(sol.status), np.asarray(sol.x, dtype=float)


def _lp_feasible(A, lo, hi) -> bool | None:
    """Whether ``lo <= Az <= hi`` admits a point (HiGHS), ``None`` when HiGHS gives no verdict."""
    up, dn = np.isfinite(hi), np.isfinite(lo)
    G = np.vstack([A[up], -A[dn]])
    if G.shape[0] == 0:
        return True
    res = linprog(np.zeros(A.shape[1]), A_ub=G, b_ub=np.concatenate([hi[up], -lo[dn]]),
                  bounds=[(None, None)] * A.shape[1], method="highs")  # fmt: skip
    return True if res.status == 0 else (False if res.status == 2 else None)


def _kkt(H, f, A, lo, hi, z, y, tol=1e-8) -> list[str]:
    """The KKT conditions of one answer, written out independently; returns the ones that fail."""
    bad = []
    v = A @ z
    scale_p = np.maximum(1.0, np.abs(A) @ np.abs(z))
    if np.any(v > hi + tol * scale_p) or np.any(v < lo - tol * scale_p):
        bad.append("primal")
    r = H @ z + f + A.T @ y
    scale_d = max(1.0, float(np.max(np.abs(H) @ np.abs(z) + np.abs(f) + np.abs(A.T) @ np.abs(y), initial=0.0)))
    if np.max(np.abs(r), initial=0.0) > tol * scale_d:
        bad.append("stationarity")
    for j in range(A.shape[0]):
        if y[j] > 0 and (not np.isfinite(hi[j]) or abs(hi[j] - v[j]) * y[j] > tol * scale_d * scale_p[j]):
            bad.append(f"complementarity (row {j}, upper)")
        if y[j] < 0 and (not np.isfinite(lo[j]) or abs(v[j] - lo[j]) * -y[j] > tol * scale_d * scale_p[j]):
            bad.append(f"complementarity (row {j}, lower)")
    return bad


def _exact_kkt(H, f, Aw, b) -> tuple[np.ndarray, np.ndarray] | None:
    """The exact solution (rational arithmetic) of ``[H Aw'; Aw 0] [z; y] = [-f; b]``, or ``None`` if singular."""
    n, k = H.shape[0], Aw.shape[0]
    N = n + k
    M = [[Fr(0)] * (N + 1) for _ in range(N)]
    for i in range(n):
        for j in range(n):
            M[i][j] = Fr(float(H[i, j]))
        for q in range(k):
            M[i][n + q] = M[n + q][i] = Fr(float(Aw[q, i]))
        M[i][N] = -Fr(float(f[i]))
    for q in range(k):
        M[n + q][N] = Fr(float(b[q]))
    for c in range(N):
        p = next((r for r in range(c, N) if M[r][c] != 0), None)
        if p is None:
            return None
        M[c], M[p] = M[p], M[c]
        for r in range(N):
            if r != c and M[r][c] != 0:
                g = M[r][c] / M[c][c]
                M[r] = [x - g * w for x, w in zip(M[r], M[c], strict=True)]
    sol = [float(M[i][N] / M[i][i]) for i in range(N)]
    return np.array(sol[:n]), np.array(sol[n:])


def _arbiter(H, f, A, lo, hi, signs) -> np.ndarray | None:
    """The optimum, exactly, if ``signs`` (+1/-1/0 per row) is its active set (independent rows only)."""
    act = [j for j in np.flatnonzero(signs)]
    rows: list[int] = []
    for j in act:  # drop rows that depend on the ones kept (their multipliers are not unique; z is)
        if np.linalg.matrix_rank(A[[*rows, j]]) == len(rows) + 1:
            rows.append(j)
    b = np.array([hi[j] if signs[j] > 0 else lo[j] for j in rows])
    got = _exact_kkt(H, f, A[rows], b)
    if got is None:
        return None
    z, yw = got
    y = np.zeros(A.shape[0])
    y[rows] = yw
    return z if not _kkt(H, f, A, lo, hi, z, y, tol=1e-10) else None


def _judge(H, f, A, lo, hi, status, z, y) -> None:
    """The properties of the module docstring for one member."""
    ref_status, zc = _clarabel(H, f, A, lo, hi)
    if status == "solved":
        assert np.isfinite(z).all()
        assert not _kkt(H, f, A, lo, hi, z, y), _kkt(H, f, A, lo, hi, z, y)
        if ref_status == "PrimalInfeasible":  # Clarabel is not infallible either: the LP decides
            assert _lp_feasible(A, lo, hi) is not False, "solved a problem with infeasible constraints"
        if ref_status == "Solved":
            err = np.max(np.abs(z - zc)) / max(1.0, np.max(np.abs(zc)))
            if err > AGREE:  # one of the two is inaccurate: the exact optimum of the kernel's active set decides
                truth = _arbiter(H, f, A, lo, hi, np.sign(y))
                assert truth is not None, f"{err:.2e} from Clarabel, and the kernel's active set is not optimal"
                err = np.max(np.abs(z - truth)) / max(1.0, np.max(np.abs(truth)))
                assert err <= AGREE, f"{err:.2e} from the exact optimum"
    elif status == "infeasible":
        assert _lp_feasible(A, lo, hi) is not True, "a feasible QP called infeasible"
    else:
        assert status in ("inaccurate", "max_iter", "failed")
        assert np.isnan(z).all()


# ----------------------------------------------------------------------------- the cases
def test_huge_multipliers_give_the_exact_answer() -> None:
    # min 0.5e-8 |z|^2 + 1e8 (z1 - z2) in the box [-1e3, 1e3]^2: z = (-1000, 1000) (both bounds active,
    # multipliers 1e8).  The kernel's reconstruction z0 - H^-1 A'y cancels 1e16-sized terms.
    sol = solve_batch(1e-8 * np.eye(2), [[1e8, -1e8]], np.eye(2), np.full((1, 2), -1e3), np.full((1, 2), 1e3))
    assert sol.status[0] == "solved"
    np.testing.assert_allclose(sol.z[0], [-1000.0, 1000.0], rtol=0, atol=1e-9)
    _judge(1e-8 * np.eye(2), np.array([1e8, -1e8]), np.eye(2), np.full(2, -1e3), np.full(2, 1e3), "solved",
           sol.z[0], sol.y[0])  # fmt: skip


@pytest.mark.parametrize("scale", [1e-8, 1e-4, 1e4, 1e8])
def test_scaled_boxes_are_exact(scale: float) -> None:
    # The same saturation at other scales, shared and per-member H, and through BatchedQP.
    H = scale * np.eye(3)
    f = np.array([[1e2, -1e2, 0.5]]) / scale**0.5
    lo, hi = np.full((1, 3), -2.0), np.full((1, 3), 2.0)
    want = np.clip(-f[0] / scale, -2, 2)
    for sol in (solve_batch(H, f, np.eye(3), lo, hi), solve_batch(H[None], f, np.eye(3), lo, hi)):
        assert sol.status[0] == "solved"
        np.testing.assert_allclose(sol.z[0], want, rtol=1e-12, atol=1e-9 * max(1.0, np.abs(want).max()))
    bq = BatchedQP(H, np.eye(3)).solve(f, lo, hi)
    assert bq.status[0] == "solved"
    np.testing.assert_allclose(bq.z[0], want, rtol=1e-12, atol=1e-9 * max(1.0, np.abs(want).max()))


def test_an_asymmetric_hessian_is_refused_and_rounding_is_symmetrised() -> None:
    f, A, lo, hi = np.array([[1.0, 1.0]]), np.eye(2), -np.ones((1, 2)), np.ones((1, 2))
    H = np.array([[2.0, 1.0], [0.0, 2.0]])  # the kernel reads one triangle: it would solve another problem
    with pytest.raises(QPError, match=r"symmetric: H\[0, 1\] = 1 but H\[1, 0\] = 0"):
        solve_batch(H, f, A, lo, hi)
    with pytest.raises(QPError, match=r"member 1, H\[0, 1\]"):
        solve_batch(np.stack([np.eye(2), H]), np.vstack([f, f]), A, np.vstack([lo, lo]), np.vstack([hi, hi]))
    with pytest.raises(QPError, match="symmetric"):
        SharedKernel(H, A)
    # A rounding-sized asymmetry is the symmetrised problem.
    S = np.array([[2.0, 0.5], [0.5, 2.0]])
    R = S.copy()
    R[0, 1] += 1e-13
    got = solve_batch(R, f, A, lo, hi)
    want = solve_batch(S, f, A, lo, hi)
    assert got.status[0] == "solved"
    np.testing.assert_allclose(got.z, want.z, atol=1e-12)


@pytest.mark.parametrize(
    "lo_j, hi_j, what",
    [(np.inf, np.inf, "infinite equality"), (-np.inf, -np.inf, "infinite equality"),
     (np.inf, np.inf, "member 0, row 1"), (-np.inf, -np.inf, "lo must be < inf and hi > -inf"),
     (2.0, 1.0, "lo must not exceed hi: member 0, row 1"), (np.nan, 1.0, "NaN: member 0, row 1")],
)  # fmt: skip
def test_rows_no_point_meets_are_refused_by_name(lo_j: float, hi_j: float, what: str) -> None:
    lo, hi = np.array([[-1.0, lo_j]]), np.array([[1.0, hi_j]])
    for call in (lambda: solve_batch(np.eye(2), [[1.0, 1.0]], np.eye(2), lo, hi),
                 lambda: SharedKernel(np.eye(2), np.eye(2)).solve(np.array([[1.0, 1.0]]), lo, hi),
                 lambda: BatchedQP(np.eye(2), np.eye(2)).solve([[1.0, 1.0]], lo, hi)):  # fmt: skip
        with pytest.raises(
            QPError, match=what.replace("lo", "(lo|l)").replace("hi", "(hi|u)").replace("member", "(member|agent)")
        ):
            call()


def _ill(seed: int, cond: float, n: int = 6, m: int = 9):
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    H = Q @ np.diag(np.logspace(0, np.log10(cond), n)) @ Q.T
    H = 0.5 * (H + H.T)
    A = rng.normal(size=(m, n))
    x = rng.normal(size=n)
    lo, hi = A @ x - rng.uniform(0, 1, m), A @ x + rng.uniform(0, 1, m)
    f = rng.normal(size=n) * 10.0 ** rng.uniform(0, 4)
    return H, f, A, lo, hi


@pytest.mark.parametrize("cond", [1e8, 1e10, 1e12])
def test_ill_conditioned_feasible_qps_are_never_called_infeasible_nor_solved_wrong(cond: float) -> None:
    # Feasible by construction (x satisfies every row); the kernel used to call some infeasible and to
    # report "solved" answers that break their bounds by ~5e-6.
    cases = [_ill(seed, cond) for seed in range(12)]
    for H, f, A, lo, hi in cases:
        for sol in (solve_batch(H, f[None], A, lo[None], hi[None]), solve_batch(H[None], f[None], A, lo[None],
                                                                                hi[None])):  # fmt: skip
            assert sol.status[0] != "infeasible"
            _judge(H, f, A, lo, hi, str(sol.status[0]), sol.z[0], sol.y[0])
    # The whole set as one batch (shared A, per-member H): every member judged alone.
    Hs = np.stack([c[0] for c in cases])
    sol = solve_batch(Hs, np.stack([c[1] for c in cases]), cases[0][2], np.stack([c[3] for c in cases]),
                      np.stack([c[4] for c in cases]))  # fmt: skip
    for i, (H, f, _, lo, hi) in enumerate(cases):
        if sol.status[i] == "solved":
            assert not _kkt(H, f, cases[0][2], lo, hi, sol.z[i], sol.y[i])


def test_infeasible_members_are_reported_alone_and_confirmed() -> None:
    # Rows 0 and 1 are the same constraint with disjoint bounds: member 1 is infeasible, members 0, 2 are not.
    A = np.array([[1.0, 1.0], [1.0, 1.0], [1.0, -1.0]])
    lo = np.array([[-1.0, -1.0, -5.0], [2.0, -3.0, -5.0], [-1.0, -1.0, 0.5]])
    hi = np.array([[1.0, 1.0, 5.0], [3.0, -2.0, 5.0], [1.0, 1.0, 0.6]])
    f = np.array([[1.0, 2.0], [1.0, 2.0], [-3.0, 1.0]])
    for engine in ("numba", "daqp-loop"):
        sol = solve_batch(np.eye(2), f, A, lo, hi, engine=engine)
        assert list(sol.status) == ["solved", "infeasible", "solved"]
        assert np.isnan(sol.z[1]).all()
        for i in (0, 2):
            _judge(np.eye(2), f[i], A, lo[i], hi[i], "solved", sol.z[i], sol.y[i])
    assert _lp_feasible(A, lo[1], hi[1]) is False


def test_residuals_are_reported_with_every_status() -> None:
    H, f, A, lo, hi = _ill(3, 1e2)
    sol = solve_batch(H, f[None], A, lo[None], hi[None])
    assert sol.status[0] == "solved" and sol.residuals.shape == (1, 3)
    assert np.all(sol.residuals[0] <= 1e-9)
    bq = BatchedQP(H, A).solve(f[None], lo[None], hi[None])
    assert bq.residuals.shape == (1, 3) and np.all(bq.residuals[0] <= 1e-9)
    assert "residuals" in bq.solution(0).extras


# ----------------------------------------------------------------------------- properties
@st.composite
def _qps(draw):
    """A convex QP with the degeneracies an unlucky user meets; returns (H, f, A, lo, hi)."""
    n = draw(st.integers(1, 7))
    m = draw(st.integers(0, 10))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    log_cond = draw(st.sampled_from([0.0, 2.0, 6.0, 9.0, 12.0]))
    scale = 10.0 ** draw(st.integers(-6, 6))
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    H = scale * (Q @ np.diag(np.logspace(0, log_cond, n)) @ Q.T)
    H = 0.5 * (H + H.T)
    A = rng.normal(size=(m, n)) * 10.0 ** draw(st.integers(-3, 3))
    if m >= 2 and draw(st.booleans()):
        A[1] = A[0] * draw(st.sampled_from([1.0, -1.0, 2.0]))  # a duplicate (or scaled) row
    if m >= 3 and draw(st.booleans()):
        A[2] = 0.0  # a zero row
    x = rng.normal(size=n) * 10.0 ** draw(st.integers(-2, 2))
    v = A @ x
    width = rng.uniform(0, 1, m) * 10.0 ** draw(st.integers(-3, 2))
    lo, hi = v - width, v + rng.uniform(0, 1, m) * width
    kind = rng.integers(0, 4, m) if m else np.zeros(0, dtype=int)
    lo = np.where(kind == 1, -np.inf, lo)  # one-sided rows
    hi = np.where(kind == 2, np.inf, hi)
    eq = kind == 3
    lo[eq] = hi[eq] = v[eq]  # equality rows through a feasible point
    if m >= 1 and draw(st.booleans()) and draw(st.booleans()):  # make the set infeasible (sometimes)
        j = int(rng.integers(0, m))
        if np.any(A[j]):
            lo[j], hi[j] = v[j] + 1.0 + abs(v[j]), v[j] + 2.0 + abs(v[j])
            if m >= 2:
                A[(j + 1) % m] = A[j]
                lo[(j + 1) % m], hi[(j + 1) % m] = -np.inf, v[j]
    if m >= 3 and np.allclose(A[2], 0):  # a zero row must admit 0
        lo[2], hi[2] = min(lo[2], 0.0), max(hi[2], 0.0)
    f = rng.normal(size=n) * 10.0 ** draw(st.integers(-3, 5))
    return H, f, A, lo, hi


@PROPS
@given(_qps())
def test_kernel_solved_means_right_shared_and_per_member(qp) -> None:
    H, f, A, lo, hi = qp
    for Hb in (H, H[None]):
        sol = solve_batch(Hb, f[None], A, lo[None], hi[None])
        _judge(H, f, A, lo, hi, str(sol.status[0]), sol.z[0], sol.y[0])


@settings(derandomize=True, deadline=None, max_examples=50, suppress_health_check=[HealthCheck.too_slow])
@given(_qps())
def test_daqp_loop_and_batched_engines_solved_means_right(qp) -> None:
    H, f, A, lo, hi = qp
    sol = solve_batch(H, f[None], A, lo[None], hi[None], engine="daqp-loop")
    _judge(H, f, A, lo, hi, str(sol.status[0]), sol.z[0], sol.y[0])
    if not kernel.exact_cond(H) < 1e15:  # BatchedQP refuses a Hessian that is not positive definite
        return
    try:
        qps = [BatchedQP(H, A, backend=e) for e in ("kernel", "numpy")]
    except QPError:  # check_hessian's own definiteness test
        return
    for bq in qps:
        b = bq.solve(f[None], lo[None], hi[None])
        _judge(H, f, A, lo, hi, str(b.status[0]), b.z[0], b.y[0])


@settings(derandomize=True, deadline=None, max_examples=30, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_qps(), min_size=2, max_size=5))
def test_a_batch_judges_every_member_alone(qps) -> None:
    # Members of one size in one call (per-member H, A and bounds): each answer as if solved alone.
    n = qps[0][0].shape[0]
    m = qps[0][2].shape[0]
    same = [q for q in qps if q[0].shape[0] == n and q[2].shape[0] == m]
    H = np.stack([q[0] for q in same])
    A = np.stack([q[2] for q in same])
    f = np.stack([q[1] for q in same])
    lo, hi = np.stack([q[3] for q in same]), np.stack([q[4] for q in same])
    sol = solve_batch(H, f, A, lo, hi)
    for i, (Hi, fi, Ai, loi, hii) in enumerate(same):
        _judge(Hi, fi, Ai, loi, hii, str(sol.status[i]), sol.z[i], sol.y[i])


def test_a_daqp_that_refuses_the_hessian_fails_members_never_raises(monkeypatch) -> None:
    # BatchedQP's numpy engine hands the members its rounds do not settle to a DAQP model set up once; DAQP
    # factorises P itself and may refuse one that passed the definiteness check (it then raised a raw
    # "Model has not been set up" RuntimeError at the first update).
    import daqp

    class Refusing:  # what daqp.Model does with a Hessian it cannot factorise
        def setup(self, *args, **kwargs):
            return (-1, 0.0)

        def update(self, *args, **kwargs):
            raise RuntimeError("Model has not been set up. Call setup() first.")

    monkeypatch.setattr(daqp, "Model", Refusing)
    H = np.array([[2.0, 0.3], [0.3, 1.0]])
    A = np.vstack([np.eye(2), [[1.0, 1.0], [1.0, -1.0], [2.0, 1.0]]])
    f = np.array([[-40.0, 35.0], [1.0, 1.0]])
    lo, hi = np.tile(np.full(5, -1.0), (2, 1)), np.tile(np.full(5, 1.0), (2, 1))
    bq = BatchedQP(H, A, backend="numpy", max_rounds=0)  # every constrained member goes to DAQP
    sol = bq.solve(f, lo, hi)
    for i in range(2):
        _judge(H, f[i], A, lo[i], hi[i], str(sol.status[i]), sol.z[i], sol.y[i])


@pytest.mark.parametrize(
    "kwargs, match",
    [(dict(H="abc"), "H must be a real numeric array"), (dict(H=np.eye(2) * (1 + 1j)), "H must be a real numeric"),
     (dict(A=1e300 * np.eye(2)), "A must be at most 1e"), (dict(f=[[1e200, 0.0]]), "f must be at most 1e"),
     (dict(lo=[[-1e200, -1.0]]), "finite lo must be at most"), (dict(working=[[0.5, 1.5]]), "working must hold"),
     (dict(working=[[5, -7]]), "working must hold"), (dict(primal_tol=float("nan")), "primal_tol must be a finite"),
     (dict(dual_tol=0.0), "dual_tol must be a finite"), (dict(max_iter=-1), "max_iter must be an integer")],
)  # fmt: skip
def test_malformed_inputs_are_refused_by_name(kwargs, match: str) -> None:
    args = dict(H=np.eye(2), f=[[1.0, 1.0]], A=np.eye(2), lo=[[-1.0, -1.0]], hi=[[1.0, 1.0]])
    args.update(kwargs)
    with pytest.raises(QPError, match=match):
        solve_batch(**args)


def test_a_member_whose_hessian_is_not_positive_definite_fails_alone() -> None:
    # Per-member Hessians (the fleet RTI): a non-convex member must not be "solved" by the second try (its
    # stationary points satisfy the residual checks); the others are unaffected.
    H = np.stack([np.eye(2), -np.eye(2), np.diag([1.0, 0.0])])
    f, lo, hi = np.ones((3, 2)), -np.ones((3, 2)), np.ones((3, 2))
    for engine in ("numba", "daqp-loop"):
        sol = solve_batch(H, f, np.eye(2), lo, hi, engine=engine)
        assert list(sol.status) == ["solved", "failed", "failed"]
        np.testing.assert_allclose(sol.z[0], [-1.0, -1.0], atol=1e-12)
        assert np.isnan(sol.z[1:]).all()
