"""BatchedQP against per-agent DAQP (an independent exact solver) over closed-loop sequences."""

from __future__ import annotations

import functools

import daqp
import numpy as np
import pytest

import solvers
from dmpc.bench.sets import record_set as _record_set
from dmpc.bench.team import record_team
from solvers.batched import FALLBACK, UNCONSTRAINED, WARM_SET, BatchedQP

EXACT = 1e-8
record_set = functools.cache(_record_set)  # one closed-loop recording per (set, Hp, Hu, quick)


def record_steps(N, steps, **kwargs):
    """The team's closed loop through dmpc.simulate, as (steps, agents, ...) arrays."""
    rec = record_team(N, steps, **kwargs)
    seq = rec.stepwise()
    seq.row_labels = rec.row_labels
    return seq


def daqp_reference(P, C, q, l, u):
    """Raw ``daqp.solve`` per agent (cold), the reference the issue names."""
    out = np.empty_like(q)
    for i in range(q.shape[0]):
        x, _, flag, _ = daqp.solve(P, q[i], C, u[i], l[i], primal_tol=1e-12)
        assert flag == 1
        out[i] = x
    return out


@pytest.mark.parametrize("Hp,Hu", [(10, 5), (30, 10)])
def test_batched_equals_daqp_over_closed_loop(Hp, Hu):
    seq = record_steps(60, 25, Hp=Hp, Hu=Hu, seed=3)
    bq = BatchedQP(seq.P, seq.C)
    methods = set()
    for q, l, u in zip(seq.q, seq.l, seq.u):
        res = bq.solve(q, l, u)
        assert res.found.all()
        ref = daqp_reference(seq.P, seq.C, q, l, u)
        assert np.max(np.abs(res.z - ref)) < EXACT
        # multipliers satisfy stationarity in the original row numbering
        r = res.z @ seq.P + q + res.y @ seq.C
        assert np.max(np.abs(r)) < 1e-8 * (1 + np.abs(q).max())
        methods.update(np.unique(res.method).tolist())
    # warm-start hits and misses (found by enumeration or DAQP) both exercised
    assert UNCONSTRAINED in methods and WARM_SET in methods
    assert len(methods - {UNCONSTRAINED, WARM_SET}) >= 1


def test_fallback_path_equals_daqp():
    seq = record_steps(40, 6, seed=5)
    bq = BatchedQP(seq.P, seq.C, max_rounds=1, backend="numpy")  # only the warm candidate, then DAQP
    seen_fallback = False
    for q, l, u in zip(seq.q, seq.l, seq.u):
        res = bq.solve(q, l, u)
        seen_fallback |= bool(np.any(res.method == FALLBACK))
        np.testing.assert_allclose(res.z, daqp_reference(seq.P, seq.C, q, l, u), atol=EXACT)
    assert seen_fallback


def test_degenerate_duplicate_rows_match_daqp():
    qps = record_set("di-degenerate", 10, 5).qps()
    P, C = qps[0].P, qps[0].C
    q = np.stack([qp.q for qp in qps])
    l = np.stack([qp.l for qp in qps])
    u = np.stack([qp.u for qp in qps])
    res = BatchedQP(P, C).solve(q, l, u)
    np.testing.assert_allclose(res.z, daqp_reference(P, C, q, l, u), atol=EXACT)
    for i, qp in enumerate(qps):
        assert qp.dual_residual(res.z[i], res.y[i]) < 1e-8


def test_infeasible_members_flagged_individually():
    seq = record_steps(20, 2, seed=1)
    q, l, u = seq.q[1].copy(), seq.l[1].copy(), seq.u[1].copy()
    labels = np.array(seq.row_labels)
    du0 = np.flatnonzero(labels == "du")[0]
    u0 = np.flatnonzero(labels == "u")[0]
    bad = [3, 11]
    for i in bad:  # du_0 in [0.15, 0.2] and, through the u row, du_0 <= 0.1: empty
        l[i, du0], u[i, du0] = 0.15, 0.2
        l[i, u0], u[i, u0] = min(l[i, u0], 0.1), 0.1
        assert daqp.solve(seq.P, q[i], seq.C, u[i], l[i])[2] == -1  # the reference agrees it is infeasible
    res = BatchedQP(seq.P, seq.C).solve(q, l, u)
    ok = np.setdiff1d(np.arange(20), bad)
    np.testing.assert_allclose(res.z[ok], daqp_reference(seq.P, seq.C, q[ok], l[ok], u[ok]), atol=EXACT)
    assert res.found[ok].all()
    assert list(res.status[bad]) == ["infeasible", "infeasible"]
    assert not res.found[bad].any()
    assert np.isnan(res.z[bad]).all()


def test_infeasible_members_simple():
    P = np.eye(2)
    C = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    q = np.array([[1.0, 1.0], [0.0, 0.0], [-1.0, 2.0]])
    l = np.array([[-1.0, -np.inf, -1.0], [1.0, -np.inf, 1.0], [-1.0, -np.inf, -1.0]])
    u = np.array([[1.0, 1.0, 1.0], [np.inf, 1.0, np.inf], [1.0, 1.0, 1.0]])
    res = BatchedQP(P, C).solve(q, l, u)
    assert list(res.status) == ["solved", "infeasible", "solved"]
    assert res.stats["infeasible"] == 1
    np.testing.assert_allclose(res.z[[0, 2]], daqp_reference(P, C, q[[0, 2]], l[[0, 2]], u[[0, 2]]), atol=EXACT)


def test_batched_backend_single_agent():
    qps = [qp for qp in record_set("di-active", 10, 5).qps() if qp.name.endswith("-a1")]
    ws = solvers.make("batched")
    ws.setup(qps[0].P, qps[0].C)
    for qp in qps:
        sol = ws.solve(qp.q, qp.l, qp.u)
        x = daqp.solve(qp.P, qp.q, qp.C, qp.u, qp.l, primal_tol=1e-12)[0]
        np.testing.assert_allclose(sol.z, x, atol=EXACT)


def test_reset_on_team_size_change():
    seq = record_steps(10, 2, seed=2)
    bq = BatchedQP(seq.P, seq.C)
    bq.solve(seq.q[0], seq.l[0], seq.u[0])
    res = bq.solve(seq.q[1][:4], seq.l[1][:4], seq.u[1][:4])
    np.testing.assert_allclose(
        res.z, daqp_reference(seq.P, seq.C, seq.q[1][:4], seq.l[1][:4], seq.u[1][:4]), atol=EXACT
    )
