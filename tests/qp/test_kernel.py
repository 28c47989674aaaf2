"""The compiled batched kernel (solvers.kernel) against DAQP, an independent exact active-set solver.

Every comparison is with raw ``daqp.solve`` per member (cold, primal_tol 1e-12) and with the KKT
conditions measured by numpy; the recorded QP sets come from the real closed loop.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import daqp
import numpy as np
import pytest

import dmpc
import solvers
from dmpc.bench.team import record_team, team_controller
from solvers import kernel
from solvers.batched import ENUMERATED, WARM_SET, BatchedQP
from solvers.bench.sets import load_dir
from solvers.errors import QPError
from solvers.kernel import kkt_residuals, solve_batch

EXACT = 1e-8
pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba not available")


def daqp_each(H, f, A, lo, hi):
    """(z (N, n), flags (N,)): raw ``daqp.solve`` of every member, cold."""
    N, n = f.shape
    Z, flags = np.full((N, n), np.nan), np.empty(N, dtype=int)
    for i in range(N):
        Hi = H if H.ndim == 2 else H[i]
        Ai = A if A.ndim == 2 else A[i]
        x, _, flag, _ = daqp.solve(Hi, f[i], Ai, hi[i].copy(), lo[i].copy(), primal_tol=1e-12)
        flags[i] = flag
        if flag == 1:
            Z[i] = x
    return Z, flags


def random_members(seed, N, n, m, ridge, scale):
    """``(H (N, n, n) SPD, f (N, n), A (N, m, n))`` drawn from a seeded generator."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((N, n, n))
    H = M @ M.transpose(0, 2, 1) + ridge * np.eye(n)
    return rng, H, scale * rng.standard_normal((N, n)), rng.standard_normal((N, m, n))


def assert_kkt(H, f, A, lo, hi, sol, members=None):
    res = kkt_residuals(H, f, A, lo, hi, sol.z, sol.y)
    sel = slice(None) if members is None else members
    scale = 1.0 + np.abs(f).max()
    assert res["stationarity"][sel].max() < 1e-9 * scale
    assert res["primal"][sel].max() < 1e-8
    assert res["dual"][sel].max() == 0.0
    assert res["complementarity"][sel].max() < 1e-7 * scale


@pytest.mark.parametrize("Hp,Hu", [(10, 5), (30, 10)])
def test_kernel_equals_daqp_over_recorded_closed_loop(Hp, Hu):
    """Replay the team's recorded closed loop in order (warm starts see the real history)."""
    seq = record_team(80, 20, Hp=Hp, Hu=Hu, seed=4).stepwise()
    bq = BatchedQP(seq.P, seq.C, backend="kernel")
    assert bq.backend == "kernel"
    changed = warm = 0
    for q, l, u in zip(seq.q, seq.l, seq.u):
        res = bq.solve(q, l, u)
        ref, flags = daqp_each(seq.P, q, seq.C, l, u)
        assert (flags == 1).all() and res.found.all()
        assert np.max(np.abs(res.z - ref)) < EXACT
        assert_kkt(seq.P, q, seq.C, l, u, res)
        changed += int(np.sum(res.method == ENUMERATED))
        warm += int(np.sum(res.method == WARM_SET))
    assert changed > 100 and warm > 100  # members whose active set changes, and members it does not


def test_kernel_on_every_packaged_recording():
    """The packaged closed-loop sets (SI/DI, active, inactive, degenerate with duplicate rows), in order."""
    recs = load_dir()
    assert len(recs) >= 10
    for rec in recs:
        seq = rec.stepwise()
        P, C = seq.P, seq.C
        work = None
        for q, l, u in zip(seq.q, seq.l, seq.u):
            sol = solve_batch(P, q, C, l, u, work)
            work = sol.working
            ref, flags = daqp_each(P, q, C, l, u)
            ok = flags == 1
            assert (sol.found == ok).all(), rec.name
            assert np.max(np.abs(sol.z[ok] - ref[ok]), initial=0.0) < EXACT, rec.name


def test_per_member_matrices_equal_daqp():
    """Each member its own H and A (the RTI case): random SPD Hessians, random dense rows, two-sided bounds."""
    N, n, m = 60, 12, 30
    rng, H, f, A = random_members(7, N, n, m, ridge=0.1, scale=5.0)
    lo, hi = -rng.uniform(0.2, 2.0, (N, m)), rng.uniform(0.2, 2.0, (N, m))
    lo[:, :5], hi[:, 25:] = -np.inf, np.inf
    sol = solve_batch(H, f, A, lo, hi)
    ref, flags = daqp_each(H, f, A, lo, hi)
    assert (flags == 1).all() and sol.found.all()
    assert np.max(np.abs(sol.z - ref)) < EXACT
    assert_kkt(H, f, A, lo, hi, sol)
    assert sol.iterations.max() > 3  # real active-set work
    # Warm start from the final working sets: nothing left to change.
    again = solve_batch(H, f, A, lo, hi, sol.working)
    assert (again.iterations == 0).all() and again.stats["warm_hits"] == N
    assert np.max(np.abs(again.z - sol.z)) < 1e-12
    # A warm start from a wrong working set (another member's) still ends at the optimum.
    shuffled = solve_batch(H, f, A, lo, hi, np.roll(sol.working, 1, axis=0))
    assert np.max(np.abs(shuffled.z - ref)) < EXACT


def test_infeasible_members_flagged_alone():
    """Members whose constraints contradict each other (a row and its duplicate with disjoint bounds)."""
    N, n, m = 30, 8, 16
    _, H, f, A = random_members(3, N, n, m, ridge=0.5, scale=3.0)
    lo, hi = -np.ones((N, m)), np.ones((N, m))
    bad = np.array([2, 9, 10, 27])
    A[bad, 1] = A[bad, 0]
    lo[bad, 1], hi[bad, 1] = 1.5, np.inf  # a_0 z <= 1 and a_0 z >= 1.5
    shared_A = A[bad[0]]  # rows 0 and 1 identical
    cases = {"per member": (H, A), "shared": (H[0], shared_A)}
    for name, (Hs, As) in cases.items():
        sol = solve_batch(Hs, f, As, lo, hi)
        ref, flags = daqp_each(Hs, f, As, lo, hi)
        assert (flags[bad] == -1).all(), name
        assert list(sol.status[bad]) == ["infeasible"] * bad.size, name
        assert np.isnan(sol.z[bad]).all() and not sol.working[bad].any()
        ok = np.setdiff1d(np.arange(N), bad)
        assert (flags[ok] == 1).all() and sol.found[ok].all(), name
        assert np.max(np.abs(sol.z[ok] - ref[ok])) < EXACT, name
        assert_kkt(Hs, f, As, lo, hi, sol, ok)
        assert sol.stats["infeasible"] == bad.size


def test_equality_rows_and_duplicates():
    """``lo == hi`` rows are equalities; duplicated rows with different bounds take the tighter one."""
    rng = np.random.default_rng(11)
    N, n = 25, 6
    H = np.eye(n) * 2.0 + 0.1
    A = np.vstack([np.eye(n), np.eye(n)[:2], rng.standard_normal((3, n))])
    m = A.shape[0]
    f = rng.standard_normal((N, n))
    lo, hi = np.full((N, m), -0.3), np.full((N, m), 0.3)
    lo[:, 6], hi[:, 6] = -0.1, 0.05  # duplicate of row 0, tighter
    lo[:, 8], hi[:, 8] = 0.2, 0.2  # an equality
    sol = solve_batch(H, f, A, lo, hi)
    ref, flags = daqp_each(H, f, A, lo, hi)
    assert (flags == 1).all() and sol.found.all()
    assert np.max(np.abs(sol.z - ref)) < EXACT
    np.testing.assert_allclose(sol.z @ A[8], 0.2, atol=1e-9)
    assert_kkt(H, f, A, lo, hi, sol)


def test_loop_with_kernel_equals_per_agent_daqp():
    """dmpc.simulate(strategy="batched") through the kernel reproduces per-agent DAQP in closed loop."""
    from dmpc.bench.team import NeighbourTopology, random_neighbours

    rng = np.random.default_rng(0)
    N = 30
    mpc = team_controller()
    topology = NeighbourTopology(random_neighbours(N, rng))
    x0 = np.zeros((N, 4))
    x0[:, :2] = rng.uniform(-2.0, 10.0, (N, 2))
    batched = dmpc.simulate(mpc, topology, x0, 40, strategy="batched", progress=False)
    per_agent = dmpc.simulate(mpc, topology, x0, 40, dmpc.TeamOptions(solver="daqp"), progress=False)
    assert not batched.fallback.any()
    assert np.max(np.abs(batched.x - per_agent.x)) < 1e-8
    assert np.max(np.abs(batched.u - per_agent.u)) < 1e-8


def test_bad_input_is_refused_by_name():
    H, A = np.eye(2), np.eye(2)
    f, lo, hi = np.zeros((3, 2)), -np.ones((3, 2)), np.ones((3, 2))
    with pytest.raises(QPError, match=r"H must have shape"):
        solve_batch(np.eye(3), f, A, lo, hi)
    with pytest.raises(QPError, match=r"lo and hi must have shape \(3, 2\)"):
        solve_batch(H, f, A, lo[:, :1], hi)
    bad = f.copy()
    bad[1, 0] = np.nan
    with pytest.raises(QPError, match="f must be finite"):
        solve_batch(H, bad, A, lo, hi)
    lo2 = lo.copy()
    lo2[2, 1] = 5.0
    with pytest.raises(QPError, match=r"lo must not exceed hi: member 2, row 1"):
        solve_batch(H, f, A, lo2, hi)
    with pytest.raises(QPError, match="engine must be"):
        solve_batch(H, f, A, lo, hi, engine="fast")
    with pytest.raises(QPError, match=r"working must have shape"):
        solve_batch(H, f, A, lo, hi, np.zeros((3, 5), dtype=np.int8))
    with pytest.raises(QPError, match="backend must be one of"):
        BatchedQP(H, A, backend="gpu")


def test_batchedqp_engine_keyword_is_deprecated_for_backend():
    """The old keyword, attribute and setting still work for one release, each with a DeprecationWarning."""
    H, A = np.eye(2), np.eye(2)
    with pytest.warns(DeprecationWarning, match=r"BatchedQP\(engine=...\) is deprecated: use backend="):
        bq = BatchedQP(H, A, engine="numpy")
    assert bq.backend == "numpy"
    with pytest.warns(DeprecationWarning, match="BatchedQP.engine is deprecated"):
        assert bq.engine == "numpy"
    with pytest.raises(QPError, match="backend must be one of"), pytest.warns(DeprecationWarning):
        BatchedQP(H, A, engine="gpu")
    with pytest.warns(DeprecationWarning, match="'batched' setting 'engine' is deprecated"):
        backend = solvers.make("batched", engine="numpy")
    assert backend.settings == {"backend": "numpy"}


_CHILD = """
import json, sys
import numpy as np
from solvers import kernel
from solvers.batched import BatchedQP
d = np.load(sys.argv[1])
bq = BatchedQP(d["P"], d["C"])
res = bq.solve(d["q"], d["l"], d["u"])
sol = kernel.solve_batch(d["H"], d["f"], d["A"], d["lo"], d["hi"])
np.savez(sys.argv[2], z=res.z, zm=sol.z)
print(json.dumps({"available": kernel.AVAILABLE, "backend": bq.backend, "kernel_engine": sol.engine}))
"""


def test_fallback_without_numba_gives_the_same_answers(tmp_path: Path):
    """With numba switched off (DMPC_NO_NUMBA) the numpy path and the DAQP loop give the kernel's answers."""
    seq = record_team(40, 3, seed=9).stepwise()
    q, l, u = seq.q[2], seq.l[2], seq.u[2]
    N, n, m = 20, 8, 14
    _, H, f, A = random_members(2, N, n, m, ridge=0.2, scale=4.0)
    lo, hi = -np.ones((N, m)), np.ones((N, m))
    data = tmp_path / "in.npz"
    np.savez(data, P=seq.P, C=seq.C, q=q, l=l, u=u, H=H, f=f, A=A, lo=lo, hi=hi)
    env = {**os.environ, "DMPC_NO_NUMBA": "1"}
    out = subprocess.run([sys.executable, "-c", _CHILD, str(data), str(tmp_path / "out.npz")], env=env,
                         capture_output=True, text=True, timeout=300, check=True)  # fmt: skip
    info = json.loads(out.stdout.strip().splitlines()[-1])
    assert info == {"available": False, "backend": "numpy", "kernel_engine": "daqp-loop"}
    child = np.load(tmp_path / "out.npz")
    here = BatchedQP(seq.P, seq.C, backend="kernel").solve(q, l, u)
    np.testing.assert_allclose(child["z"], here.z, atol=EXACT)
    np.testing.assert_allclose(child["zm"], solve_batch(H, f, A, lo, hi).z, atol=EXACT)


@pytest.mark.parametrize("batched", [False, True])
def test_the_one_pass_hessian_check_refuses_what_the_plain_checks_refuse(batched: bool) -> None:
    # The compiled pass over H (finite, magnitude, symmetry, symmetrised copy) against the numpy rules it
    # replaces: the same refusals and messages, and (H + H') / 2 bit for bit.
    rng = np.random.default_rng(7)
    B = rng.standard_normal((3, 4, 4))
    H = B @ B.transpose(0, 2, 1) + 4.0 * np.eye(4)
    H[1, 0, 2] += 1e-13  # rounding asymmetry: symmetrised
    f, A, lo, hi = np.zeros((3, 4)), np.eye(4), -np.ones((3, 4)), np.ones((3, 4))
    Hb = H if batched else H[1]
    Hs = kernel._check_batch(Hb, f, A, lo, hi, None)[0]
    ref = 0.5 * (Hb + np.swapaxes(Hb, -1, -2))
    assert np.array_equal(Hs, ref) and np.array_equal(Hs, np.swapaxes(Hs, -1, -2))
    exact = 0.5 * (H + H.transpose(0, 2, 1))
    assert kernel._check_batch(exact, f, A, lo, hi, None)[0] is exact  # already symmetric: no copy
    for where in [(0, 0), (2, 3), (3, 1)]:  # the diagonal, the lower and the upper triangle
        for value, match in [(np.nan, "H must be finite"), (np.inf, "H must be finite"), (-np.inf, "H must be finite"),
                             (1e200, r"H must be at most 1e\+150 in magnitude .* got 1e\+200")]:  # fmt: skip
            bad = Hb.copy()
            bad[(..., *where)] = value
            with pytest.raises(QPError, match=match):
                solve_batch(bad, f, A, lo, hi)
    skew = Hb.copy()
    skew[(..., 3, 1)] += 1e-3
    with pytest.raises(QPError, match=r"H must be symmetric: (member 0, )?H\[1, 3\]"):
        solve_batch(skew, f, A, lo, hi)


def test_an_int8_working_set_is_checked_and_not_modified() -> None:
    H, A = np.eye(2), np.eye(2)
    f, lo, hi = np.array([[-5.0, 5.0]]), -np.ones((1, 2)), np.ones((1, 2))
    for bad in ([[2, 0]], [[0, -2]], [[127, 0]], [[-128, 1]]):
        with pytest.raises(QPError, match="working must hold -1"):
            solve_batch(H, f, A, lo, hi, np.array(bad, dtype=np.int8))
    warm = np.array([[0, 0]], dtype=np.int8)
    sol = solve_batch(H, f, A, lo, hi, warm)
    assert warm.tolist() == [[0, 0]]  # the caller's array is the input, not the output
    assert sol.working.tolist() == [[1, -1]] and list(sol.status) == ["solved"]
    np.testing.assert_allclose(sol.z[0], [1.0, -1.0], atol=1e-12)


def test_members_with_and_without_active_rows_in_one_batch_match_independent_answers() -> None:
    # Per-member H (the team RTI's case): members whose optimum is interior (no active row: z = -H^-1 f) and
    # members with active rows, in one call, warm and cold, against numpy's solve and against DAQP.
    rng = np.random.default_rng(11)
    N, n = 6, 5
    B = rng.standard_normal((N, n, n))
    H = B @ B.transpose(0, 2, 1) + n * np.eye(n)
    A = np.vstack([np.eye(n), np.diff(np.eye(n), axis=0)])
    m = A.shape[0]
    f = rng.standard_normal((N, n)) * np.array([0.1, 0.1, 0.1, 30.0, 30.0, 30.0])[:, None]
    lo, hi = -np.ones((N, m)), np.ones((N, m))
    for warm in (None, np.ones((N, m), dtype=np.int8)):
        sol = solve_batch(H, f, A, lo, hi, warm, engine="numba")
        assert list(sol.status) == ["solved"] * N
        for i in range(N):
            z_free = np.linalg.solve(H[i], -f[i])
            if np.all(np.abs(A @ z_free) < 1 - 1e-6):  # interior: the unconstrained optimum, no active row
                np.testing.assert_allclose(sol.z[i], z_free, atol=1e-12)
                assert not np.any(sol.working[i])
            x, _, exitflag, _ = daqp.solve(H[i], f[i], A, hi[i], lo[i], np.zeros(m, dtype=np.int32))
            assert exitflag == 1
            np.testing.assert_allclose(sol.z[i], x, atol=1e-8)
    interior = [np.all(np.abs(A @ np.linalg.solve(H[i], -f[i])) < 1 - 1e-6) for i in range(N)]
    assert any(interior) and not all(interior)  # both kinds are in the batch


def test_per_member_sparse_rows_of_different_patterns_equal_daqp() -> None:
    # The per-member path multiplies by A over its nonzeros (CSR rows, rebuilt for each member's own A):
    # members whose rows have different zero patterns (an all-zero row among them, bounds around 0) against DAQP.
    N, n, m = 12, 8, 14
    rng, H, f, A = random_members(23, N, n, m, ridge=0.5, scale=4.0)
    A[rng.random(A.shape) < 0.6] = 0.0
    A[:, 3, :] = 0.0  # a row with no nonzero: 0 within [lo, hi], never active
    lo, hi = -rng.uniform(0.1, 1.0, (N, m)), rng.uniform(0.1, 1.0, (N, m))
    ref, flags = daqp_each(H, f, A, lo, hi)
    for A_in in (A, A[0]):  # per member, and the first member's rows shared by all
        want = ref if A_in is A else daqp_each(H, f, np.broadcast_to(A[0], A.shape).copy(), lo, hi)[0]
        sol = solve_batch(H, f, A_in, lo, hi, engine="numba")
        assert sol.found.all() and (flags == 1).all()
        assert np.max(np.abs(sol.z - want)) < EXACT
        assert_kkt(H, f, A if A_in is A else np.broadcast_to(A[0], A.shape), lo, hi, sol)
        assert not np.any(sol.working[:, 3])


def test_the_hessian_check_reads_magnitude_finiteness_and_asymmetry_as_numpy_does():
    rng = np.random.default_rng(21)
    for trial in range(40):
        N, n = int(rng.integers(1, 12)), int(rng.integers(1, 30))
        G = rng.normal(size=(N, n, n + 3)) * 10.0 ** rng.uniform(-150, 150, (N, 1, 1))  # H finite
        H = G @ G.transpose(0, 2, 1)
        if trial % 4 == 1:  # rounding-level asymmetry and signed zeros
            H[:, 0, -1] *= 1 + 1e-15
            H[:, -1, 0] = -0.0
        if trial % 4 == 2:  # subnormal members
            H *= 1e-320
        worst, scale = np.empty(N), np.empty(N)
        assert kernel._inspect(np.ascontiguousarray(H), worst, scale)
        assert np.array_equal(worst, np.abs(H - H.transpose(0, 2, 1)).max(axis=(1, 2)))
        assert np.array_equal(scale, np.maximum(1.0, np.abs(H).max(axis=(1, 2))))
        bad = np.ascontiguousarray(H)
        bad[rng.integers(N), rng.integers(n), rng.integers(n)] = rng.choice([np.inf, -np.inf, np.nan])
        assert not kernel._inspect(bad, worst, scale)
